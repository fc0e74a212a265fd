"""The default electro-deformation run, `mpirun -n 2 python -m coupling.run` (scenes/electrodeformation.toml, 16
voltage steps to 2 V): wall time against the 300 s goal, split into meshing, field assembly + solve, tractions and
shell solves, and the fixed-point and Newton iterations per step; the paper's Table 4 CPU times are quoted beside it.
It runs the scene once per case (`--cases`, default: the scene as it is, then Aitken's relaxation instead of
IQN-ILS, then gmsh at every fixed-point iteration instead of the moving mesh) and compares each case with the first:
time ratios, fixed-point totals and the relative difference of the final diameters and force.

`--against DIR` pairs every case with another checkout's code (DIR/.venv/bin/python in DIR, e.g. a `git worktree`
of main): `--repeats` pairs per case, alternating (theirs, ours), so both see the same machine load; the report's
`paired` holds each run's wall, split, iteration counts and load average, and the median wall ratio ours/theirs.

`.venv/bin/python -m benchmarks.coupled [--quick] [--cases scene aitken none remesh homotopy unstabilised iga]` runs
coupling.run as a subprocess and reads its results.json ("timings" are rank 0's seconds summed over the run; each
step's record holds its own); it writes benchmarks/out/coupled.json and keeps each run's folder beside it
(coupled_<case>_run/). A run that stops is reported with its converged steps and its output, and the script exits
1. One run per case: at minutes per run, repeats do not fit.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

from benchmarks import OUT, ROOT, command_line, median, write_report
from coupling import api

GOAL_WALL_S = 300.0
# Table 4: overall CPU time of the electro-mechanical coupling (p = 3, 24^2 shell / 28^3 field control points), and
# the converged FEM of ref. [13]; quoted, not measured here, on the authors' machine.
PAPER_CPU_S = {"iga_p3_quoted": 4959.0, "fem_ref13_quoted": 48075.0}
QUICK = ["electric.steps=2", "electric.voltage_V=0.5", "discretization.degree=2", "discretization.ctrl_per_dir=8"]
QUICK_FEM = ["field_mesh.membrane_size_um=0.8"]  # the FEM field's coarser mesh (the IGA field keeps its defaults)
PARTS = ("mesh_s", "solve_s", "traction_s", "shell_s")
# finer parts where the code reports them: solve_s's assembly, GAMG set-up and Krylov solve (FEM; IGA: assembly and
# direct solve), the spring's eigensolves (mode_s, in no other part) and its probes' field solves (probe_s, within
# the field's parts)
DETAIL = ("assembly_s", "pc_setup_s", "linear_solve_s", "mode_s", "probe_s")
COUNTS = ("gmsh_meshes", "moved_meshes", "spring_probes", "krylov_iterations", "pc_setups")
# Each case: the overrides of the default scene that make it.
CASES = {"scene": [], "iqn-ils": ["coupling.acceleration=iqn-ils"], "aitken": ["coupling.acceleration=aitken"],
         "none": ["coupling.acceleration=none"], "remesh": ["field_mesh.motion=remesh"],
         "homotopy": ["solver.fallback=homotopy"],
         # the field on NURBS patches sharing the membrane patch (field_iga) instead of gmsh + dolfinx; its solve_s
         # is split into assembly and the direct solve (field_split_s)
         "iga": [],
         # the scheme before the soft-mode spring (Aitken, homotopy, 80 Newton iterations), on today's anchored
         # tractions and step-start remeshing: at 1.75 V it wanders and cuts (docs/instability.md); no time limit
         "unstabilised": ["coupling.stabilisation=false", "coupling.acceleration=aitken", "solver.fallback=homotopy",
                          "solver.max_iterations=80"]}
DEFAULT_CASES = ("scene", "aitken", "remesh")
SCENE, IGA_SCENE = "scenes/electrodeformation.toml", "scenes/electrodeformation_iga.toml"


def scene_of(case: str) -> str:
    """The scene file a case overrides: the IGA case takes the IGA twin (the FEM mesh's keys are not its)."""
    return IGA_SCENE if case == "iga" else SCENE
FINAL = ("axial_um", "transverse_um", "polar_um", "force_z_half_pN")


def run_scene(ranks: int, scene: str, overrides: list[str], folder: Path, root: Path = ROOT) \
        -> tuple[float, dict, dict | None]:
    """Wall time, results.json and, for a run that stopped, its exit code, reason and stderr tail (None when it
    ran). The run is coupling.api.launch's (mpirun -n ranks python -m coupling.run, quiet); root: the checkout whose
    code runs (its .venv's python and its scene file), this one by default."""
    shutil.rmtree(folder, ignore_errors=True)  # no surfaces of an earlier run left beside this one's
    t0 = time.perf_counter()
    done = api.launch(root / scene, folder, overrides, ranks=ranks, checkout=None if root == ROOT else root)
    wall = time.perf_counter() - t0
    path = folder / "results.json"
    results = json.loads(path.read_text()) if path.exists() else {"steps": []}
    failure = None
    if done.returncode != 0:
        failure = {"exit_code": done.returncode, "reason": api.launch_failure(done),
                   "stderr_tail": done.stderr[-2000:]}
    return wall, results, failure


def summarise(wall: float, results: dict) -> dict:
    timings = results.get("timings", dict.fromkeys(PARTS, 0.0))
    steps = results["steps"]
    accounted = sum(timings[k] for k in PARTS)
    split = {**{k: timings[k] for k in PARTS}, "other_s": wall - accounted}
    fixed_point = [s["fixed_point_iterations"] for s in steps]
    step_walls = sorted(s["wall_s"] for s in steps)
    return {
        "wall_s": wall, "run_wall_s": results["wall_s"], "split_s": split,
        "split_share": {k: v / wall for k, v in split.items()},
        "steps": [{k: s[k] for k in ("step", "load", "fixed_point_iterations", "substeps", "newton_iterations",
                                     "fixed_point_criterion", "wall_s", "axial_um", "transverse_um", "polar_um",
                                     "force_z_half_pN")}
                  for s in steps],
        "fixed_point_iterations_per_step": fixed_point,
        "fixed_point_iterations_total": sum(fixed_point),
        "newton_iterations_per_step": [s["newton_iterations"] for s in steps],
        "slowest_step_over_median": step_walls[-1] / step_walls[len(step_walls) // 2] if steps else None,
        "field": results.get("field", {}), "shell": results.get("mechanics", {}),
        "meshes": {k: timings.get(k, 0) for k in ("gmsh_meshes", "moved_meshes", "spring_probes")},
        "counts": {k: timings[k] for k in COUNTS if k in timings},
        "field_split_s": {k: timings[k] for k in DETAIL if k in timings},
        "final": {k: steps[-1][k] for k in ("load",) + FINAL} if steps else {},
    }


def compare(first: dict, other: dict) -> dict:
    """Another case against the first: time ratios and the relative change of the final observables."""
    return {"wall_over_first": other["wall_s"] / first["wall_s"],
            **{f"{k}_over_first": other["split_s"][k] / max(first["split_s"][k], 1e-300) for k in PARTS},
            "final_relative_difference": {k: other["final"][k] / first["final"][k] - 1.0 for k in FINAL},
            "fixed_point_iterations_total": {"first": first["fixed_point_iterations_total"],
                                             "this": other["fixed_point_iterations_total"]}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.coupled", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"{', '.join(QUICK)} (CI smoke test)")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(DEFAULT_CASES),
                   help="runs of the default scene to make and compare with the first")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--against", type=Path, default=None, help="another checkout to pair each case with")
    p.add_argument("--repeats", type=int, default=1, help="pairs per case with --against")
    args = p.parse_args(argv)
    if args.ranks < 1:
        raise ValueError(f"--ranks = {args.ranks}: must be >= 1")
    if args.repeats < 1:
        raise ValueError(f"--repeats = {args.repeats}: must be >= 1")
    if args.against is not None:
        return paired(args, argv)
    out = args.out or OUT / ("coupled_quick.json" if args.quick else "coupled.json")
    base = QUICK if args.quick else []
    runs, failed = {}, None
    for case in args.cases:
        overrides = base + (QUICK_FEM if args.quick and case != "iga" else []) + CASES[case]
        # the run's own outputs stay beside the report (benchmarks/out is git-ignored), to look into a stopped run
        folder = out.with_name(f"{out.stem}_{case}_run")
        wall, results, failure = run_scene(args.ranks, scene_of(case), overrides, folder)
        if failure is not None and not results["steps"]:
            write_report(out, {"failed": failure, "case": case, "wall_s": wall},
                         command_line("benchmarks.coupled", argv))
            print(f"[coupled] coupling.run ({case}) failed before its first step:\n{failure['stderr_tail']}",
                  file=sys.stderr)
            return 1
        summary = summarise(wall, results)
        summary["case"] = {"name": case, "scene": scene_of(case), "overrides": overrides, "run_folder": str(folder),
                           "command": f"mpirun -n {args.ranks} python -m coupling.run {scene_of(case)}"
                                      + "".join(f" --set {o}" for o in overrides)}
        summary["failed"] = failure
        runs[case] = summary
        sp = summary["split_s"]
        print(f"[coupled] {case}: wall {wall:.1f} s (goal {GOAL_WALL_S:g} s): mesh {sp['mesh_s']:.1f}  field "
              f"{sp['solve_s']:.1f}  traction {sp['traction_s']:.1f}  shell {sp['shell_s']:.1f}  other "
              f"{sp['other_s']:.1f} s; gmsh meshes {summary['meshes']['gmsh_meshes']}, moved "
              f"{summary['meshes']['moved_meshes']}, spring probes {summary['meshes']['spring_probes']}; "
              f"fixed-point iterations "
              f"{summary['fixed_point_iterations_per_step']}; Newton {summary['newton_iterations_per_step']}",
              flush=True)
        if failure is not None:
            failed = failed or case
            print(f"[coupled] coupling.run ({case}) stopped after {len(summary['steps'])} steps:\n"
                  f"{failure['stderr_tail']}", file=sys.stderr)
    first = runs[args.cases[0]]
    wall = first["wall_s"]
    report = {"case": {"ranks": args.ranks, **first["case"]},
              **{k: v for k, v in first.items() if k != "case"},
              "goal": {"wall_s": GOAL_WALL_S, "met": first["failed"] is None and wall <= GOAL_WALL_S},
              "paper_table4_cpu_s": PAPER_CPU_S,
              "ratios": {"wall_over_goal": wall / GOAL_WALL_S,
                         **{f"paper_{k}_over_wall": v / wall for k, v in PAPER_CPU_S.items()}},
              "cases": runs,
              "versus_first": {name: compare(first, r) for name, r in runs.items()
                               if name != args.cases[0] and r["failed"] is None and first["failed"] is None}}
    write_report(out, report, command_line("benchmarks.coupled", argv))
    print(f"[coupled] -> {out}", flush=True)
    return 1 if failed else 0


def paired(args, argv) -> int:
    """Each case run by the --against checkout and by this one, alternately, --repeats times."""
    out = args.out or OUT / ("coupled_paired_quick.json" if args.quick else "coupled_paired.json")
    against = args.against.resolve()
    report, failed = {}, False
    for case in args.cases:
        runs = []
        base = (QUICK + (QUICK_FEM if case != "iga" else [])) if args.quick else []
        for repeat in range(args.repeats):
            for code, root in (("against", against), ("this", ROOT)):
                folder = out.with_name(f"{out.stem}_{case}_{code}_{repeat}_run")
                load = os.getloadavg()[0]
                wall, results, failure = run_scene(args.ranks, scene_of(case), base + CASES[case], folder, root)
                summary = summarise(wall, results) if results["steps"] else {"wall_s": wall}
                runs.append({"code": code, "root": str(root), "load_1min_before": load, "failed": failure,
                             **{k: summary.get(k) for k in ("wall_s", "split_s", "field_split_s", "counts",
                                                            "fixed_point_iterations_per_step",
                                                            "newton_iterations_per_step", "final")}})
                failed = failed or failure is not None
                print(f"[coupled] {case} {code} #{repeat}: wall {wall:.1f} s (load {load:.1f}); "
                      f"{summary.get('split_s')}; {summary.get('field_split_s')}; {summary.get('counts')}",
                      flush=True)
        walls = {code: [r["wall_s"] for r in runs if r["code"] == code] for code in ("against", "this")}
        report[case] = {"runs": runs, "wall_ratio_this_over_against":
                        [t / a for t, a in zip(walls["this"], walls["against"])],
                        "median_wall_s": {code: median(w) for code, w in walls.items()}}
    write_report(out, {"against": str(against), "ranks": args.ranks, "paired": report},
                 command_line("benchmarks.coupled", argv))
    print(f"[coupled] -> {out}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
