"""Timing of the shell assembly at p = 3, 24 x 24 control points (the paper's uniform tweezers net): q_int alone,
q_int with K_int, and the sparse LU of the symmetry-reduced tangent that Newton factorises at every iteration.

Run from the repository root: `.venv/bin/python benchmarks/shell_assembly.py [--repeat N]`. Reports the median
CPU time (time.process_time, so other jobs on a shared machine count less) and the median wall time of N calls,
and writes benchmarks/out/shell_assembly.json. Set OPENBLAS_NUM_THREADS=1 for stable numbers.
"""
import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import scipy  # noqa: E402

from shell_iga.constitutive import PARAMETER_SETS  # noqa: E402
from shell_iga.geometry import rbc_octant  # noqa: E402
from shell_iga.model import tweezers_model  # noqa: E402
from shell_iga.newton import TangentSolver  # noqa: E402


def _timed(fn, repeat):
    """Median CPU and wall seconds of `repeat` calls of fn(), after one warm-up call."""
    fn()
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return {"cpu_s": statistics.median(cpu), "wall_s": statistics.median(wall), "repeat": repeat,
            "cpu_min_s": min(cpu), "wall_min_s": min(wall)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--degree", type=int, default=3)
    parser.add_argument("--ctrl", type=int, default=24)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "shell_assembly.json")
    args = parser.parse_args(argv)

    surface, _ = rbc_octant(args.degree, args.ctrl)
    model = tweezers_model(surface, PARAMETER_SETS["set1"])
    shell = model.shell
    X = model.X
    # two mildly perturbed nets, alternated so that no call reuses the state of the previous one
    nets = [X + 1e-3 * np.random.default_rng(seed).standard_normal(X.shape) for seed in (0, 1)]
    calls = iter(range(10 ** 9))

    def x():
        return nets[next(calls) % 2]
    a = 1e-3 * np.random.default_rng(1).standard_normal(model.n_dof)

    results = {
        "residual": _timed(lambda: shell.residual_and_tangent(x(), with_tangent=False), args.repeat),
        "residual_and_tangent": _timed(lambda: shell.residual_and_tangent(x(), with_tangent=True), args.repeat),
        "energy": _timed(lambda: shell.energy(x()), args.repeat),
    }
    reduced = model.tangent(a, 0.0)
    results["splu_reduced_tangent"] = _timed(lambda: TangentSolver(reduced), args.repeat)
    results["splu_reduced_tangent"]["n_dof"] = int(reduced.sparse.shape[0])
    results["splu_reduced_tangent"]["nnz"] = int(reduced.sparse.nnz)

    report = {
        "case": {"degree": args.degree, "ctrl_per_dir": args.ctrl, "n_points": int(len(shell.weight)),
                 "terms": list(shell.terms)},
        "timings": results,
        "environment": {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
                        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
                        "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg())},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    for name, t in results.items():
        print(f"{name:24s} cpu {1e3 * t['cpu_s']:8.1f} ms   wall {1e3 * t['wall_s']:8.1f} ms")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
