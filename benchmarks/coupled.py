"""The default electro-deformation run, `mpirun -n 2 python -m coupling.run` (scenes/electrodeformation.toml, 16
voltage steps to 2 V): wall time against the 300 s goal, split into meshing, field assembly + solve, tractions and
shell solves, and the fixed-point iterations per step; the paper's Table 4 CPU times are quoted beside it.

`.venv/bin/python -m benchmarks.coupled [--quick]` runs coupling.run as a subprocess and reads its results.json
("timings" are rank 0's cumulative seconds, one entry per converged step); it writes benchmarks/out/coupled.json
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

GOAL_WALL_S = 300.0
# Table 4: overall CPU time of the electro-mechanical coupling (p = 3, 24^2 shell / 28^3 field control points), and
# the converged FEM of ref. [13]; quoted, not measured here, on the authors' machine.
PAPER_CPU_S = {"iga_p3_quoted": 4959.0, "fem_ref13_quoted": 48075.0}
QUICK = ["electric.steps=2", "electric.voltage_V=0.5", "discretization.degree=2", "discretization.ctrl_per_dir=8",
         "field_mesh.membrane_size_um=0.8"]
PARTS = ("mesh_s", "solve_s", "traction_s", "shell_s")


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
        "final": {k: steps[-1][k] for k in ("load", "axial_um", "transverse_um", "polar_um", "force_z_half_pN")},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.coupled", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"{', '.join(QUICK)} (CI smoke test)")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.ranks < 1:
        raise ValueError(f"--ranks = {args.ranks}: must be >= 1")
    out = args.out or OUT / ("coupled_quick.json" if args.quick else "coupled.json")
    overrides = QUICK if args.quick else []
    # the run's own outputs stay beside the report (benchmarks/out is git-ignored), to look into a stopped run
    folder = out.with_name(out.stem + "_run")
    wall, results, failure = run_scene(args.ranks, overrides, folder)
    if failure is not None and not results["steps"]:
        write_report(out, {"failed": failure, "wall_s": wall}, command_line("benchmarks.coupled", argv))
        print(f"[coupled] coupling.run failed before its first step:\n{failure['stderr_tail']}", file=sys.stderr)
        return 1
    summary = summarise(wall, results)
    report = {"case": {"scene": "scenes/electrodeformation.toml", "overrides": overrides, "ranks": args.ranks,
                       "run_folder": str(folder), "command": f"mpirun -n {args.ranks} python -m coupling.run"
                                  + "".join(f" --set {o}" for o in overrides)},
              **summary,
              "failed": failure,
              "goal": {"wall_s": GOAL_WALL_S, "met": failure is None and wall <= GOAL_WALL_S},
              "paper_table4_cpu_s": PAPER_CPU_S,
              "ratios": {"wall_over_goal": wall / GOAL_WALL_S,
                         **{f"paper_{k}_over_wall": v / wall for k, v in PAPER_CPU_S.items()}}}
    write_report(out, report, command_line("benchmarks.coupled", argv))
    s = summary["split_s"]
    print(f"[coupled] wall {wall:.1f} s (goal {GOAL_WALL_S:g} s): mesh {s['mesh_s']:.1f}  field {s['solve_s']:.1f}  "
          f"traction {s['traction_s']:.1f}  shell {s['shell_s']:.1f}  other {s['other_s']:.1f} s; fixed-point "
          f"iterations {summary['fixed_point_iterations_per_step']} -> {out}", flush=True)
    if failure is not None:
        print(f"[coupled] coupling.run stopped after {len(summary['steps'])} steps:\n{failure['stderr_tail']}"
              f"{failure['stdout_tail'][-600:]}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
