"""The default electro-deformation run, `mpirun -n 2 python -m coupling.run` (scenes/electrodeformation.toml, 16
voltage steps to 2 V): wall time against the 300 s goal, split into meshing, field assembly + solve, tractions and
shell solves, and the fixed-point iterations per step; the paper's Table 4 CPU times are quoted beside it.
With `--motion both` (the default) it runs the scene twice, meshing with gmsh at every fixed-point iteration
(field_mesh.motion = "remesh") and moving the last gmsh mesh with the membrane ("move"), and compares their times
and final diameters; the top-level figures are those of the scene's own setting.

`.venv/bin/python -m benchmarks.coupled [--quick]` runs coupling.run as a subprocess and reads its results.json
("timings" are rank 0's seconds summed over the run; each step's record holds its own); it writes
benchmarks/out/coupled.json
and keeps the run's folder beside it (coupled_run/). A run that stops is reported with its converged steps and its
output, and the script exits 1. One run: at minutes per run, repeats do not fit.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import OUT, ROOT, command_line, mpi_env, write_report
from coupling.scene import load_scene

GOAL_WALL_S = 300.0
# Table 4: overall CPU time of the electro-mechanical coupling (p = 3, 24^2 shell / 28^3 field control points), and
# the converged FEM of ref. [13]; quoted, not measured here, on the authors' machine.
PAPER_CPU_S = {"iga_p3_quoted": 4959.0, "fem_ref13_quoted": 48075.0}
QUICK = ["electric.steps=2", "electric.voltage_V=0.5", "discretization.degree=2", "discretization.ctrl_per_dir=8",
         "field_mesh.membrane_size_um=0.8"]
PARTS = ("mesh_s", "solve_s", "traction_s", "shell_s")
MOTIONS = ("remesh", "move")
FINAL = ("axial_um", "transverse_um", "polar_um", "force_z_half_pN")


def run_scene(ranks: int, overrides: list[str], folder: Path) -> tuple[float, dict, dict | None]:
    """Wall time, results.json and, for a run that stopped, its exit code and output tails (None when it ran)."""
    cmd = ["mpirun", "-n", str(ranks), sys.executable, "-m", "coupling.run", "--out", str(folder)]
    for item in overrides:
        cmd += ["--set", item]
    shutil.rmtree(folder, ignore_errors=True)  # no surfaces of an earlier run left beside this one's
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=mpi_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    path = folder / "results.json"
    results = json.loads(path.read_text()) if path.exists() else {"steps": []}
    failure = None
    if done.returncode != 0:
        failure = {"exit_code": done.returncode, "stderr_tail": done.stderr[-2000:],
                   "stdout_tail": done.stdout[-2000:]}
    return wall, results, failure


def summarise(wall: float, results: dict) -> dict:
    timings = results.get("timings", dict.fromkeys(PARTS, 0.0))
    steps = results["steps"]
    accounted = sum(timings[k] for k in PARTS)
    split = {**{k: timings[k] for k in PARTS}, "other_s": wall - accounted}
    fixed_point = [s["fixed_point_iterations"] for s in steps]
    return {
        "wall_s": wall, "run_wall_s": results["wall_s"], "split_s": split,
        "split_share": {k: v / wall for k, v in split.items()},
        "steps": [{k: s[k] for k in ("step", "load", "fixed_point_iterations", "substeps", "newton_iterations",
                                     "wall_s", "axial_um", "transverse_um", "polar_um", "force_z_half_pN")}
                  for s in steps],
        "fixed_point_iterations_per_step": fixed_point,
        "fixed_point_iterations_total": sum(fixed_point),
        "field": results.get("field", {}), "shell": results.get("mechanics", {}),
        "meshes": {k: timings.get(k, 0) for k in ("gmsh_meshes", "moved_meshes")},
        "final": {k: steps[-1][k] for k in ("load",) + FINAL},
    }


def compare(remesh: dict, move: dict) -> dict:
    """Moving against remeshing: time ratios and the relative change of the final observables."""
    return {"wall_move_over_remesh": move["wall_s"] / remesh["wall_s"],
            "mesh_move_over_remesh": move["split_s"]["mesh_s"] / remesh["split_s"]["mesh_s"],
            "final_relative_difference": {k: move["final"][k] / remesh["final"][k] - 1.0 for k in FINAL},
            "fixed_point_iterations_total": {"remesh": remesh["fixed_point_iterations_total"],
                                             "move": move["fixed_point_iterations_total"]}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.coupled", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"{', '.join(QUICK)} (CI smoke test)")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--motion", choices=MOTIONS + ("both",), default="both",
                   help="field mesh motion to run (both: remesh then move, compared)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.ranks < 1:
        raise ValueError(f"--ranks = {args.ranks}: must be >= 1")
    out = args.out or OUT / ("coupled_quick.json" if args.quick else "coupled.json")
    base = QUICK if args.quick else []
    default_motion = load_scene(ROOT / "scenes" / "electrodeformation.toml")["field_mesh"]["motion"]
    motions = MOTIONS if args.motion == "both" else (args.motion,)
    runs, failed = {}, None
    for motion in sorted(motions, key=lambda m: m != default_motion):  # the scene's own setting first
        overrides = base + [f"field_mesh.motion={motion}"]
        # the run's own outputs stay beside the report (benchmarks/out is git-ignored), to look into a stopped run
        folder = out.with_name(f"{out.stem}_{motion}_run")
        wall, results, failure = run_scene(args.ranks, overrides, folder)
        if failure is not None and not results["steps"]:
            write_report(out, {"failed": failure, "motion": motion, "wall_s": wall},
                         command_line("benchmarks.coupled", argv))
            print(f"[coupled] coupling.run ({motion}) failed before its first step:\n{failure['stderr_tail']}",
                  file=sys.stderr)
            return 1
        summary = summarise(wall, results)
        summary["case"] = {"motion": motion, "overrides": overrides, "run_folder": str(folder),
                           "command": f"mpirun -n {args.ranks} python -m coupling.run"
                                      + "".join(f" --set {o}" for o in overrides)}
        summary["failed"] = failure
        runs[motion] = summary
        sp = summary["split_s"]
        print(f"[coupled] {motion}: wall {wall:.1f} s (goal {GOAL_WALL_S:g} s): mesh {sp['mesh_s']:.1f}  field "
              f"{sp['solve_s']:.1f}  traction {sp['traction_s']:.1f}  shell {sp['shell_s']:.1f}  other "
              f"{sp['other_s']:.1f} s; gmsh meshes {summary['meshes']['gmsh_meshes']}, moved "
              f"{summary['meshes']['moved_meshes']}; fixed-point iterations "
              f"{summary['fixed_point_iterations_per_step']}", flush=True)
        if failure is not None:
            failed = failed or motion
            print(f"[coupled] coupling.run ({motion}) stopped after {len(summary['steps'])} steps:\n"
                  f"{failure['stderr_tail']}{failure['stdout_tail'][-600:]}", file=sys.stderr)
    head = runs[next(iter(runs))]
    wall = head["wall_s"]
    report = {"case": {"scene": "scenes/electrodeformation.toml", "ranks": args.ranks, **head["case"]},
              **{k: v for k, v in head.items() if k != "case"},
              "goal": {"wall_s": GOAL_WALL_S, "met": head["failed"] is None and wall <= GOAL_WALL_S},
              "paper_table4_cpu_s": PAPER_CPU_S,
              "ratios": {"wall_over_goal": wall / GOAL_WALL_S,
                         **{f"paper_{k}_over_wall": v / wall for k, v in PAPER_CPU_S.items()}},
              "motions": runs}
    if len(runs) == 2 and not any(r["failed"] for r in runs.values()):
        report["move_vs_remesh"] = compare(runs["remesh"], runs["move"])
    write_report(out, report, command_line("benchmarks.coupled", argv))
    print(f"[coupled] -> {out}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
