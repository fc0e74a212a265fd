"""`python -m studies.table4 [--quick] [--out DIR] [--run LABEL] [--timeout S] [--report-only]`: the paper's Table 4
like for like (issue 19, item 6).

The coupled 2 V scene (Sec. 5.2) with each field method on `mpirun -n 2`: IGA (scenes/electrodeformation_iga.toml)
at its default and one level finer, FEM P2 (scenes/electrodeformation.toml) at its default membrane size and
refined. Matched accuracy: every run's 2 V state (axial, transverse, polar diameter, half-cell z force) is measured
against one reference, the finest run of the method whose two finest runs differ least (the field study's rule,
studies.refinement_field); the FEM row matching IGA is the cheapest FEM run whose state error is at most the IGA
default's. The table prints shell and field unknowns, CPU time (both ranks), wall time and the 2 V state beside the
paper's Table 4 (quoted). Output in DIR (default results/table4): table4.csv, table4.json, table4.md and runs/<label>/.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as studies.refinement: before numpy loads OpenBLAS

from coupling.executors import SerialExecutor, run_all  # noqa: E402
from coupling.run import INPUT_ERROR  # noqa: E402
from studies.extrapolation import extrapolate  # noqa: E402
from studies.refinement_runs import COLUMNS, RunSpec, run_coupled  # noqa: E402
from studies.table import RunTable  # noqa: E402
from studies.table4_report import stored_rows, table4_markdown  # noqa: E402

FEM_SCENE, IGA_SCENE = "electrodeformation.toml", "electrodeformation_iga.toml"
STATE = ("axial_um", "transverse_um", "polar_um", "force_z_half_pN")
# IGA field elements (uv, interior, offset, near, far): the scene's defaults (coupling.scene) and 1.5x finer.
IGA_LEVELS = {"default": (8, 3, 2, 3, 3), "fine": (12, 5, 3, 5, 5)}
# FEM P2 membrane sizes [um]: the scene's 0.4 and refinements (the mesh is graded away from the membrane; field
# unknowns grew as h^-1.37 from 0.4 to 0.25, h^-1.65 from 0.25 to 0.15). 0.15, 0.11 and 0.09: h = 0.4, 0.3, 0.25 were
# 1.4e-3, 6.9e-4, 4.7e-4 off the IGA fine run at order 2.2 in h, which put the IGA default's 8.5e-5 at h = 0.114;
# h = 0.15 (1.9e-4, order 1.75 from 0.25) moved it to about 0.095 (docs/table4.md).
FEM_SIZES = (0.4, 0.3, 0.25, 0.15, 0.11, 0.09)
# --quick: the pipeline in a few minutes; p = 2, 8 x 8 shell, 1 V in one step, coarse fields (not a measurement).
QUICK_SHELL = ("discretization.degree=2", "discretization.ctrl_per_dir=8", "electric.voltage_V=1.0",
               "electric.steps=1")
QUICK_IGA = {"default": (4, 2, 1, 2, 2), "fine": (6, 3, 2, 3, 3)}
QUICK_FEM = (0.8, 0.6)
# The triangle shell (shell_fem, docs/fem_shell.md section 5) with each field method at its default: the scenes
# the IGA shell's t4_iga_default and t4_fem_P2_h0.4 are twins of, so that the four rows shell x field are measured.
# Not on the field methods' paths (match): their states differ by the shell's discretisation, not the field's.
FEM_SHELL_ROWS = {"t4_femshell_iga": ("electrodeformation_fem_shell_iga.toml", "iga"),
                  "t4_femshell_fem_P2_h0.4": ("electrodeformation_fem_shell.toml", "fem")}
QUICK_FEM_SHELL = ("discretization.fem_elements_per_edge=8",)


def _iga(level: str, elements: tuple[int, ...], extra: tuple[str, ...] = ()) -> RunSpec:
    keys = ("elements_uv", "elements_interior", "elements_offset", "elements_near", "elements_far")
    return RunSpec("table4", f"t4_iga_{level}", IGA_SCENE,
                   extra + tuple(f"field_iga.{k}={n}" for k, n in zip(keys, elements)))


def _fem(h: float, extra: tuple[str, ...] = ()) -> RunSpec:
    return RunSpec("table4", f"t4_fem_P2_h{h:g}", FEM_SCENE, extra + (f"field_mesh.membrane_size_um={h}",))


def table4_specs(quick: bool) -> list[RunSpec]:
    """IGA default and fine, then FEM coarse to fine (the default first, so an interrupted study has both methods)."""
    if quick:
        fem_quick = QUICK_SHELL + ("field_mesh.geometry_order=1", "field_mesh.max_size_um=5.0")
        shells = {"iga": QUICK_SHELL + QUICK_FEM_SHELL + tuple(f"field_iga.{k}={n}" for k, n in zip(
            ("elements_uv", "elements_interior", "elements_offset", "elements_near", "elements_far"),
            QUICK_IGA["default"])) + ("field_iga.degree=2",),
                  "fem": fem_quick + QUICK_FEM_SHELL + (f"field_mesh.membrane_size_um={QUICK_FEM[0]}",)}
        return [_iga(k, e, QUICK_SHELL + ("field_iga.degree=2",)) for k, e in QUICK_IGA.items()] + \
               [_fem(h, fem_quick) for h in QUICK_FEM] + _fem_shell(shells)
    return [_iga(k, e) for k, e in IGA_LEVELS.items()] + [_fem(h) for h in FEM_SIZES] + _fem_shell()


def _fem_shell(overrides: dict | None = None) -> list[RunSpec]:
    return [RunSpec("table4", label, scene, (overrides or {}).get(field, ()))
            for label, (scene, field) in FEM_SHELL_ROWS.items()]


def fem_shell(row: dict) -> bool:
    """A row of the triangle shell (FEM_SHELL_ROWS)."""
    return row["label"] in FEM_SHELL_ROWS


def state_error(row: dict, ref: dict) -> float:
    """Largest relative difference of the 2 V state (three diameters and the half-cell force) from `ref`."""
    return max(abs(row[k] - ref[k]) / abs(ref[k]) for k in STATE)


def _method(row: dict) -> str:
    """The row's field method."""
    if fem_shell(row):
        return FEM_SHELL_ROWS[row["label"]][1]
    return "iga" if row["label"].startswith("t4_iga") else "fem"


def shells(rows: list[dict]) -> dict:
    """The four rows shell x field method at the scenes' defaults (IGA shell: t4_iga_default, t4_fem_P2_h0.4):
    per field method, the two shells' rows and the triangle shell's largest relative state difference from the IGA
    shell's (the same field)."""
    ok = {r["label"]: r for r in rows if r["status"] == "ok"}
    out = {}
    for field, iga, fem in (("iga", "t4_iga_default", "t4_femshell_iga"),
                            ("fem", "t4_fem_P2_h0.4", "t4_femshell_fem_P2_h0.4")):
        if iga in ok and fem in ok:
            out[field] = {"iga_shell": iga, "fem_shell": fem, "difference": state_error(ok[fem], ok[iga]),
                          "cpu_ratio": ok[iga]["cpu_s"] / ok[fem]["cpu_s"]}
    return out


def match(rows: list[dict]) -> dict:
    """The reference, every ok row's state error against it, the FEM row matching the IGA default and the cost
    ratios. The reference is the finest run (most field unknowns) of the method whose two finest runs differ least.
    Its own error (`reference_error`) is the geometric tail of its path's last changes d1, d2: d2 q / (1 - q),
    q = d2 / d1, with three runs on that path (else None); a match below that error is not resolved."""
    ok = [r for r in rows if r["status"] == "ok" and not fem_shell(r)]
    paths = {m: sorted((r for r in ok if _method(r) == m), key=lambda r: r["field_n_dof"]) for m in ("iga", "fem")}
    gaps = {m: state_error(p[-2], p[-1]) for m, p in paths.items() if len(p) >= 2}
    if not gaps:
        return {"reference": None, "reason": "no method has two finished runs: no reference"}
    best = min(gaps, key=gaps.get)
    ref = paths[best][-1]
    errors = {r["label"]: state_error(r, ref) for r in rows if r["status"] == "ok"}  # the triangle shell's too
    path = paths[best]
    tail = None
    if len(path) >= 3:
        d1, d2 = state_error(path[-3], path[-2]), gaps[best]
        tail = d2 * (d2 / d1) / (1 - d2 / d1) if d2 < d1 else math.inf  # not contracting: no estimate holds
    default = next((r for r in paths["iga"] if r["label"].endswith("_default")), None)
    other = "fem" if best == "iga" else "iga"
    out = {"reference": ref["label"], "reference_error": tail, "gaps": gaps, "errors": errors,
           "iga_default": None, "fem_match": None,
           "cross_check": _limit_check(paths[other] if len(paths[other]) >= 3 else path, ref, default)}
    if default is None:
        out["reason"] = "the IGA default run did not finish"
        return out
    out["iga_default"] = default["label"]
    if default is ref:
        out["reason"] = "the IGA default is the reference: no finer IGA run finished"
        return out
    target = errors[default["label"]]
    reached = [r for r in paths["fem"] if errors[r["label"]] <= target]
    if not reached:
        out["reason"] = (f"no FEM run reaches the IGA default's state error {target:.2e} "
                         f"(finest FEM: {min(errors[r['label']] for r in paths['fem']):.2e})" if paths["fem"] else
                         "no FEM run finished")
        out["fem_size_needed"] = _size_needed(paths["fem"], errors, target)
        if out["fem_size_needed"] is not None:
            h, q = out["fem_size_needed"]
            out["reason"] += f"; at its two finest runs' order {q:.2f} in h it would need h = {h:.3g} um"
        return out
    fem = reached[0]
    out.update(fem_match=fem["label"], resolved=None if tail is None else target > tail,
               cpu_ratio=default["cpu_s"] / fem["cpu_s"], wall_ratio=default["wall_s"] / fem["wall_s"],
               field_dof_ratio=default["field_n_dof"] / fem["field_n_dof"])
    return out


def _limit_check(path: list[dict], ref: dict, default: dict | None) -> dict | None:
    """A converged 2 V state against the reference and the IGA default: Richardson on the three finest runs of
    `path` (the other method's, else the reference's own), per state quantity, at resolution 1 / h (FEM) or
    N_dof^(1/3) (IGA). The two methods share no discretisation, so the other method's limit meeting the reference
    within its own uncertainty says the reference is that close to the converged state; None with fewer than three
    runs."""
    if len(path) < 3:
        return None
    runs = path[-3:]
    n = [1 / r["membrane_size_um"] if r["membrane_size_um"] > 0 else r["field_n_dof"] ** (1 / 3) for r in runs]
    fits = {k: extrapolate(n, [r[k] for r in runs]) for k in STATE}
    diff = {k: abs(f.value - ref[k]) / abs(ref[k]) for k, f in fits.items()}
    return {"runs": [r["label"] for r in runs], "limit": {k: f.value for k, f in fits.items()},
            "rate": {k: f.rate for k, f in fits.items()}, "method": {k: f.method for k, f in fits.items()},
            "difference": max(diff.values()),
            "iga_default_difference": None if default is None else state_error(default, {k: f.value
                                                                                        for k, f in fits.items()}),
            "uncertainty": max(f.error / abs(ref[k]) for k, f in fits.items())}


def _size_needed(fem: list[dict], errors: dict, target: float) -> tuple[float, float] | None:
    """(h, order): the membrane size at which the FEM path's error would reach `target`, e = C h^q through its two
    finest runs; None without two runs whose error falls with h."""
    if len(fem) < 2:
        return None
    coarse, fine = fem[-2], fem[-1]
    e0, e1, h0, h1 = errors[coarse["label"]], errors[fine["label"]], coarse["membrane_size_um"], fine["membrane_size_um"]
    if not (e1 > 0 and e0 > e1 and h0 > h1):
        return None
    q = math.log(e0 / e1) / math.log(h0 / h1)
    return h1 * (target / e1) ** (1 / q), q


def _table(out: Path, quick: bool, labels: tuple[str, ...]) -> RunTable:
    rows = []
    path = out / "table4.json"
    if path.exists() and labels:  # rerun some rows, keep the others of the same mode
        old = json.loads(path.read_text())
        if old.get("quick") == quick:
            rows = [r for r in stored_rows(old) if r["label"] not in labels]
    return RunTable(out, "table4", COLUMNS, {"quick": quick}, "runs", "match", rows)


def write_report(table: RunTable, quick: bool) -> dict:
    analysis = {**match(table.rows), "shells": shells(table.rows)}
    table.write(analysis)
    (table.folder / "table4.md").write_text(table4_markdown(table.rows, analysis, quick))
    return analysis


def run_table4(out: Path, quick: bool = False, labels: tuple[str, ...] = (), timeout_s: float | None = None,
               log=print) -> dict:
    """Run the rows (with `labels`, only those, keeping the others) one after the other (each on 2 ranks: two
    runs at once would share the cores and each take longer)."""
    specs = table4_specs(quick)
    known = {s.label for s in specs}
    for label in labels:
        if label not in known:
            raise ValueError(f"run = {label!r}: not a Table 4 row (known: {', '.join(sorted(known))})")
    out.mkdir(parents=True, exist_ok=True)
    table = _table(out, quick, labels)

    def done(_, row):
        row["method"] = _method(row)
        table.add(row)
        write_report(table, quick)
        log(f"[table4] {row['label']:20s} {row['status']:6s} axial {row['axial_um']:9.5f} um  "
            f"wall {row['wall_s']:7.1f} s  cpu {row['cpu_s']:7.1f} s  {row['message']}")

    jobs = [(s, out / "runs" / s.label, timeout_s) for s in specs if not labels or s.label in labels]
    run_all(SerialExecutor(), _run, jobs, on_done=done)
    return write_report(table, quick)


def _run(job) -> dict:
    spec, folder, timeout_s = job
    return run_coupled(spec, folder, timeout_s=timeout_s)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.table4", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="coarse meshes, 1 V in one step: the pipeline only")
    p.add_argument("--out", default="results/table4", help="output folder (default results/table4)")
    p.add_argument("--run", action="append", metavar="LABEL", help="run only this row, keeping the others")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="wall-time limit per run")
    p.add_argument("--report-only", action="store_true", help="table4.md again from table4.json")
    a = p.parse_args(argv)
    out = Path(a.out)
    if a.timeout is not None and not a.timeout > 0:
        print(f"--timeout = {a.timeout:g}: must be > 0", file=sys.stderr)
        return INPUT_ERROR
    if a.report_only:
        path = out / "table4.json"
        if not path.exists():
            print(f"--out = {str(out)!r}: no table4.json in that folder", file=sys.stderr)
            return INPUT_ERROR
        data = json.loads(path.read_text())
        table = RunTable(out, "table4", COLUMNS, {"quick": data["quick"]}, "runs", "match", stored_rows(data))
        write_report(table, data["quick"])
        return 0
    try:
        run_table4(out, a.quick, tuple(a.run or ()), a.timeout)
    except ValueError as err:
        print(err, file=sys.stderr)
        return INPUT_ERROR
    print(f"[table4] {out / 'table4.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
