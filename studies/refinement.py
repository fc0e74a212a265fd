"""`python -m studies.refinement [--quick] [--out DIR] [--only tweezers|electro|sets|field|spectrum] [--run LABEL]
[--executor E --workers N]`: what accuracy costs in time.

Refinement studies of the IGA shell (tweezers, Fig. 4; parameter sets, Fig. 6), of the coupled IGA shell + FEM
field (electro-deformation, Fig. 8, Table 4) and of the field alone, IGA against FEM (studies.refinement_field). Each
run is timed and added to `study.csv` / `study.json` as it completes (a failed run is a row with its message); then
come the PNG plots and `report.md`. `--only spectrum` runs studies.spectrum into DIR/spectrum (its options:
--voltage, --frequencies, --set, --parts, --ranks, and the same --executor, --workers); it is not part of the
default set of studies.
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

# Same reason as coupling.run: the shell gains nothing from BLAS threads. Before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from coupling.executors import SerialExecutor, make_executor, run_all  # noqa: E402
from coupling.model import membrane_patch  # noqa: E402
from coupling.run import INPUT_ERROR, _Parser  # noqa: E402
from coupling.scene import SceneError, load_scene  # noqa: E402
from studies.refinement_field import assign_reference, field_specs, run_field_spec  # noqa: E402
from studies.refinement_runs import COLUMNS, SCENES, RunSpec, run_coupled, run_mechanics  # noqa: E402
from studies.refinement_summary import ratio_text  # noqa: E402
from studies.table import RunTable  # noqa: E402

STUDIES = ("tweezers", "sets", "electro", "field")
TWEEZERS = "optical_tweezers.toml"
ELECTRO = "electrodeformation.toml"


# Grading ratio of the graded tweezers rows per degree, knots toward the bead (the scene's grade_toward = z_tip),
# the best of 8, 16, 32 at 10 x 10 and 14 x 14, and the finest net of each graded path: Newton kept cutting the load
# step above 150 pN for over ten minutes at p = 5, 20 x 20 and p = 2, 40 x 40 (docs/study/report.md), as did p = 2,
# 50 x 50 and p = 4, 36 x 36 on nested graded knots: the membrane at the tip collapses there (docs/graded_knots.md).
GRADED = {2: (32.0, 28), 3: (16.0, 28), 4: (16.0, 28), 5: (16.0, 14)}
QUICK_RATIO = 4.0  # the quick study's coarse nets carry no stronger grading (p = 2, 7 x 7 not even this one)
# Single graded settings beside the refinement paths (degree, ctrl/dir, [u, v] ratio): the cheapest found within 0.5 %
# (scenes/optical_tweezers.toml) and within 0.1 % of the converged value, by a sweep of ratios 8 to 64.
TUNED = ((3, 10, [32, 64]), (3, 14, 32.0))
# h-refinement of the FEM triangle shell beside them (shell_fem; docs/fem_shell.md section 4): elements per octant
# edge n, (n + 1)(n + 2) / 2 nodes, uniform meshes (tip-graded ones collapse at the tip from n = 64 on, section 4.1).
# n = 128 is sqrt(N) = 92 nodes, 24,768 unknowns, 83 s CPU measured; benchmarks.fem_tweezers runs the same levels.
FEM_LEVELS = (8, 12, 16, 24, 32, 48, 64, 96, 128)
QUICK_FEM_LEVELS = (4, 8, 16)
# The triangle shell in the coupled 2 V run (docs/fem_shell.md section 5.2): n = 16 / 24 / 32 within 1.01 / 0.50 /
# 0.32 % of the IGA shell's state, 127 / 174 / 169 s CPU measured; n = 48 was over the ten minutes a run may take.
FEM_ELECTRO_LEVELS = (16, 24, 32)


def _shell(p: int, n: int, ratio: float | list = 1.0) -> tuple[str, ...]:
    # grading_ctrl = 0: each path's ratio is its own net's, not held at the scene's 10 x 10 spans
    return (f"discretization.degree={p}", f"discretization.ctrl_per_dir={n}", f"discretization.grading_ratio={ratio}",
            "discretization.grading_ctrl=0")


def _fits(p: int, n: int, ratio: float) -> bool:
    """Whether the tweezers scene's patch on that graded net passes membrane_patch's fit check (~0.1 s)."""
    try:
        membrane_patch(load_scene(SCENES / TWEEZERS, list(_shell(p, n, ratio))))
    except SceneError:
        return False
    return True


def tweezers_specs(quick: bool) -> list[RunSpec]:
    """k-refinement of Fig. 4: degree elevation times control points per direction, coarse first, on uniform knots
    (as the paper) and then on knots graded toward the bead (the same degrees, up to each path's finest net); then
    the FEM shell's h-refinement, Fig. 4's other curve."""
    degrees, sizes, steps = ((2, 3), (7, 10, 14), 8) if quick else ((2, 3, 4, 5), (7, 10, 14, 20, 28, 40), 16)
    uniform = [RunSpec("tweezers", f"tw_p{p}_n{n}", TWEEZERS, _shell(p, n) + (f"tweezers.steps={steps}",))
               for n in sizes for p in degrees]
    # a graded path starts at the first net that carries its grading (coupling.model.FIT_TOLERANCE)
    grading = {p: (QUICK_RATIO, max(sizes)) for p in degrees} if quick else GRADED
    graded = [RunSpec("tweezers", f"tw_p{p}_n{n}_g{grading[p][0]:g}", TWEEZERS,
                      _shell(p, n, grading[p][0]) + (f"tweezers.steps={steps}",))
              for n in sizes for p in degrees if n <= grading[p][1] and _fits(p, n, grading[p][0])]
    tuned = [RunSpec("tweezers", f"tw_p{p}_n{n}_g{ratio_text(ratio)}", TWEEZERS,
                     _shell(p, n, ratio) + (f"tweezers.steps={steps}",)) for p, n, ratio in TUNED]
    fem = [RunSpec("tweezers", f"tw_fem_n{n}", TWEEZERS, ("discretization.method=fem",
                                                           f"discretization.fem_elements_per_edge={n}",
                                                           f"tweezers.steps={steps}"))
           for n in (QUICK_FEM_LEVELS if quick else FEM_LEVELS)]
    return uniform + graded + ([] if quick else tuned) + fem


def sets_specs(quick: bool) -> list[RunSpec]:
    """Fig. 6: parameter sets 1-4 of Table 2 at p = 3, 24 x 24 (quick: 10 x 10, 8 steps)."""
    n, steps = (10, 8) if quick else (24, 16)
    return [RunSpec("sets", f"set{k}_p3_n{n}", TWEEZERS,
                    _shell(3, n) + (f"material.parameter_set='set{k}'", f"tweezers.steps={steps}"))
            for k in range(1, 5)]


def electro_specs(quick: bool) -> list[RunSpec]:
    """Shell refinement at the finest field (P2, 0.4 um), then field refinement at the finest shell (p = 3, 24),
    then the triangle shell's h-refinement at that field (Fig. 8's FEM curve).

    Quick: one coarse run to 1 V in one step (straight-sided P1 mesh), to exercise the pipeline only.
    """
    def spec(p, n, element, h, extra=()):
        return RunSpec("electro", f"ed_p{p}_n{n}_{element}_h{h:g}", ELECTRO,
                       _shell(p, n) + (f"field_mesh.element='{element}'", f"field_mesh.membrane_size_um={h}")
                       + extra)
    def fem(n, element, h, extra=()):  # the triangle shell (shell_fem), Fig. 8's other curve
        return RunSpec("electro", f"ed_fem_n{n}_{element}_h{h:g}", ELECTRO,
                       ("discretization.method=fem", f"discretization.fem_elements_per_edge={n}",
                        f"field_mesh.element='{element}'", f"field_mesh.membrane_size_um={h}") + extra)
    if quick:
        coarse = ("electric.steps=1", "electric.voltage_V=1.0", "field_mesh.geometry_order=1",
                  "field_mesh.max_size_um=5.0")
        return [spec(2, 8, "P1", 0.8, coarse), fem(8, "P1", 0.8, coarse)]
    return [spec(2, 12, "P2", 0.4), spec(3, 12, "P2", 0.4), spec(3, 24, "P1", 0.6), spec(3, 24, "P2", 0.6),
            spec(3, 24, "P1", 0.4), spec(2, 24, "P2", 0.4), spec(3, 24, "P2", 0.4)] + \
        [fem(n, "P2", 0.4) for n in FEM_ELECTRO_LEVELS]


def study_table(folder: Path, quick: bool, rerun: tuple[str, ...], labels: tuple[str, ...] = ()) -> RunTable:
    """study.csv and study.json, rewritten after every run; rows not rerun (same mode) are kept: those of other
    studies, and with `labels` those of the rerun studies with other labels."""
    rows = []
    path = folder / "study.json"
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("quick") == quick:
            rows = [_from_json(r) for r in old["runs"]
                    if r["study"] not in rerun or (labels and r["label"] not in labels)]
    return RunTable(folder, "study", COLUMNS, {"quick": quick}, "runs", "summary", rows)


def _from_json(row: dict) -> dict:
    """A stored row with null read back as NaN."""
    return {k: (math.nan if v is None and k != "message" else v) for k, v in row.items()}


def _run_row(job) -> dict:
    """One study run (a top-level function, so that a process executor can send it to a worker)."""
    name, spec, folder, timeout_s = job
    if name == "field":
        return run_field_spec(spec, folder)
    if name == "electro":
        return run_coupled(spec, folder, timeout_s=timeout_s)
    return run_mechanics(spec, folder)


def run_study(out: Path, quick: bool = False, only: tuple[str, ...] = STUDIES, timeout_s: float | None = None,
              log=print, labels: tuple[str, ...] = (), executor=None) -> dict:
    """Run the chosen studies into `out` (with `labels`, only those runs of them); returns the summary (also in
    study.json and report.md). The runs go through `executor` (default serial: the study times them, and two runs
    sharing a core would each take longer), each row written as its run completes."""
    from studies.refinement_report import write_report
    from studies.refinement_summary import summarise

    executor = executor or SerialExecutor()
    for name in only:
        if name not in STUDIES:
            raise ValueError(f"only = {name!r}: must be one of {', '.join(STUDIES)}")
    specs = {"tweezers": tweezers_specs, "sets": sets_specs, "electro": electro_specs, "field": field_specs}
    known = {spec.label for name in only for spec in specs[name](quick)}
    for label in labels:
        if label not in known:
            raise ValueError(f"run = {label!r}: not a run of {', '.join(only)} (known: {', '.join(sorted(known))})")
    out.mkdir(parents=True, exist_ok=True)
    table = study_table(out, quick, only, labels)

    def done(_, row):
        table.add(row)
        log(_log_line(row))

    for name in only:
        jobs = [(name, spec, out / "runs" / spec.label, timeout_s)
                for spec in specs[name](quick) if not labels or spec.label in labels]
        run_all(executor, _run_row, jobs, on_done=done)
        if name == "field":  # the RBC's errors are against its best-converged run, known only now
            assign_reference(table.rows)
        summary = summarise(table.rows)  # after each study, so an interrupted one still leaves a report
        table.write(summary)
        write_report(out, table.rows, summary, quick)
    log(f"[study] table, plots and report.md in {out}")
    return summary


def _log_line(row: dict) -> str:
    if row["study"] == "field":  # a field solve: its errors (the RBC's are known only at the study's end)
        measured = f"unknowns {row['field_n_dof']:7g}  traction error {row['traction_error']:.2e}  " \
                   f"wall {row['wall_s']:6.2f} s"
    else:
        measured = f"axial {row['axial_um']:9.5f} um  wall {row['wall_s']:7.1f} s  cpu {row['cpu_s']:7.1f} s"
    return f"[study] {row['label']:28s} {row['status']:6s} {measured}  {row['message']}"


def rebuild_report(out: Path) -> dict:
    """Summary, plots and report.md again from the runs already in `out`/study.json (no run is repeated)."""
    from studies.refinement_report import write_report
    from studies.refinement_summary import summarise

    path = out / "study.json"
    if not path.exists():
        raise ValueError(f"--out = {str(out)!r}: no study.json in that folder")
    data = json.loads(path.read_text())
    table = study_table(out, data["quick"], ())
    summary = summarise(table.rows)
    table.write(summary)
    write_report(out, table.rows, summary, data["quick"])
    return summary


def main(argv=None) -> int:
    p = _Parser(prog="python -m studies.refinement", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small meshes, few load steps (minutes)")
    p.add_argument("--out", default="results/study", help="output folder (default results/study)")
    p.add_argument("--only", action="append", choices=STUDIES + ("spectrum",), help="run only this study "
                   "(repeatable)")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="wall-time limit per coupled run")
    p.add_argument("--run", action="append", metavar="LABEL", help="rerun only this run, keeping the others' rows "
                   "(repeatable)")
    p.add_argument("--report-only", action="store_true", help="rebuild summary, plots and report.md from study.json")
    p.add_argument("--executor", default=None, help="engine of the runs (coupling.executors; default serial for "
                   "the refinement studies, so that the timed runs do not share cores, process for the spectrum)")
    p.add_argument("--workers", type=int, default=None, help="worker count of the executor")
    from studies import spectrum

    spectrum.add_options(p.add_argument_group("--only spectrum"), engine=False)
    args = p.parse_args(argv)
    only = tuple(args.only or STUDIES)
    try:
        if "spectrum" in only:
            spectrum.run_from_args(args, Path(args.out) / "spectrum", args.quick, args.timeout)
            only = tuple(name for name in only if name != "spectrum")
        if not only:
            return 0
        if args.report_only:
            rebuild_report(Path(args.out))
        else:
            with make_executor(args.executor or "serial", args.workers) as executor:
                run_study(Path(args.out), args.quick, only, args.timeout,
                          labels=tuple(args.run or ()), executor=executor)
    except ValueError as err:  # bad input, including a SceneError from a run's overrides
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    return 0


if __name__ == "__main__":
    sys.exit(main())
