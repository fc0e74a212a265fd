"""Run every benchmark (full, or --quick for a smoke test), each in its own process, and collect the headline
numbers of their reports in benchmarks/out/summary.json (`make bench` runs this).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from benchmarks import OUT, ROOT, command_line, write_report

BENCHMARKS = ("shell_assembly", "tweezers", "field", "field_iga", "coupled")


def _command(name: str, quick: bool, out: Path) -> list[str]:
    if name == "shell_assembly":  # a script of its own (not a module) with no --quick: a small net stands in
        return [sys.executable, str(ROOT / "benchmarks" / "shell_assembly.py"), "--out", str(out),
                *(["--repeat", "2", "--degree", "2", "--ctrl", "8"] if quick else [])]
    if name == "field_iga" and quick:  # one solve per path, one MUMPS rank, a 1.5x solver case: 12 s, not 25 s
        return [sys.executable, "-m", "benchmarks.field_iga", "--out", str(out), "--quick", "--repeat", "1",
                "--ranks", "1", "--scale", "1.5"]
    return [sys.executable, "-m", f"benchmarks.{name}", "--out", str(out), *(["--quick"] if quick else [])]


def headline(name: str, report: dict) -> dict:
    """The few numbers of each report that the performance goals are stated in."""
    if name == "shell_assembly":
        t = report["timings"]
        return {k: t[k]["wall_s"] for k in ("residual", "residual_and_tangent", "splu_reduced_tangent")}
    if name == "tweezers":
        m = report["median"]
        return {"wall_s": m["wall_s"], "goal_met": report["goal"]["met"],
                "assembly_per_newton_iteration_s": m["assembly_per_newton_iteration_s"],
                "newton_iterations_per_step_mean": report["newton_iterations_per_step_mean"],
                "peak_memory_MiB": report["peak_memory_MiB"], "axial_um": report["axial_um"]}
    if name == "field":
        return {"runs": {n: {"n_dofs": r["solvers"][next(iter(r["solvers"]))]["n_dofs"], "n_cells": r["n_cells"],
                             "mesh_s": r["mesh_s"],
                             **{f"{s}_s": v["assembly_and_solve_s"] for s, v in r["solvers"].items()}}
                         for n, r in report["runs"].items()},
                "ratios": report["ratios"]}
    if name == "field_iga":
        s = report["solve"]
        return {"n_dof": s["n_dof"], **{f"{k}_wall_s": s[k]["wall_s"]["median"] for k in ("old", "new_first", "new_cached")},
                "speedup_wall_old_over_new_cached": s["speedup_wall_old_over_new_cached"],
                "solvers_s": {label: {k: v["s"] for k, v in r.items() if isinstance(v, dict) and isinstance(v.get("s"), float)}
                              for label, r in report["solvers"].items()}}
    if name == "coupled":
        return {"wall_s": report["wall_s"], "goal_met": report["goal"]["met"], "split_s": report["split_s"],
                "fixed_point_iterations_per_step": report["fixed_point_iterations_per_step"],
                "paper_table4_cpu_s": report["paper_table4_cpu_s"]}
    raise ValueError(f"benchmark = {name!r}: unknown (known: {', '.join(BENCHMARKS)})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.run_all", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="every benchmark's smoke-test mode")
    p.add_argument("--only", nargs="+", choices=BENCHMARKS, default=list(BENCHMARKS))
    p.add_argument("--out-dir", type=Path, default=OUT)
    args = p.parse_args(argv)
    suffix = "_quick" if args.quick else ""
    summary, failed = {}, []
    for name in args.only:
        out = args.out_dir / f"{name}{suffix}.json"
        t0 = time.perf_counter()
        # env: Python's snapshot, not the C environment of a caller that may be an MPI singleton (pytest is)
        done = subprocess.run(_command(name, args.quick, out), cwd=ROOT, env=dict(os.environ))
        entry = {"report": str(out), "process_wall_s": time.perf_counter() - t0, "exit_code": done.returncode}
        if done.returncode == 0:
            entry["headline"] = headline(name, json.loads(out.read_text()))
        else:
            failed.append(name)
        summary[name] = entry
    path = args.out_dir / f"summary{suffix}.json"
    write_report(path, {"quick": args.quick, "benchmarks": summary, "failed": failed},
                 command_line("benchmarks.run_all", argv))
    print(f"[run_all] wrote {path}" + (f"; FAILED: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
