"""One tangent assembly (ShellEnergy.residual_and_tangent, reduced as ShellModel's) with 1 and 2 threads, paired.

For each net (p = 3, rbc_octant, a fixed deformed state), `--repeat` pairs of calls with ShellEnergy.threads 1 then
2 (the first pair dropped): the process CPU (time.process_time, every thread), the calling thread's CPU
(time.thread_time: what is left on the critical path when the second thread has a core of its own) and the wall
(perf_counter), medians and ranges, and the median of the pairs' wall ratios. docs/shell_cost.md "Two threads".

`.venv/bin/python benchmarks/shell_threads.py [--ctrl 24 40] [--repeat 9]`
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from shell_iga.assembly import TERMS, ShellEnergy  # noqa: E402
from shell_iga.constitutive import PARAMETER_SETS  # noqa: E402
from shell_iga.geometry import rbc_octant  # noqa: E402
from shell_iga.quadrature import gauss_quadrature  # noqa: E402
from shell_iga.symmetry import symmetry_reduction  # noqa: E402


def paired(n, repeat):
    surface, _ = rbc_octant(3, n)
    X = surface.control_points.reshape(-1)
    T = symmetry_reduction(*surface.shape, surface.control_points).tocsr()
    x = X + T @ (5e-3 * np.random.default_rng(11).standard_normal(T.shape[1]))
    shell = ShellEnergy(gauss_quadrature(surface), X, PARAMETER_SETS["set1"], TERMS, copies=8)
    reduction = shell.reduction(T)
    times = {1: [], 2: []}
    load = os.getloadavg()[0]
    for _ in range(repeat + 1):
        for threads in (1, 2):
            shell.threads = threads
            c0, t0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
            shell.residual_and_tangent(x, reduction=reduction)
            times[threads].append((time.process_time() - c0, time.thread_time() - t0, time.perf_counter() - w0))
    print(f"p=3 {n}x{n}: {len(shell._chunks)} blocks, load {load:.2f} -> {os.getloadavg()[0]:.2f}")
    for threads in (1, 2):
        ms = 1e3 * np.array(times[threads][1:])
        cells = "  ".join(f"{name} {np.median(ms[:, k]):6.1f} [{ms[:, k].min():.1f}-{ms[:, k].max():.1f}]"
                          for k, name in enumerate(("process cpu", "calling thread cpu", "wall")))
        print(f"  threads {threads}: {cells} ms")
    ratio = np.array(times[2][1:])[:, 2] / np.array(times[1][1:])[:, 2]
    print(f"  wall 2 / 1 threads, paired: median {np.median(ratio):.3f} [{ratio.min():.3f}-{ratio.max():.3f}]",
          flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ctrl", type=int, nargs="+", default=[24, 40])
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args(argv)
    for n in args.ctrl:
        paired(n, args.repeat)


if __name__ == "__main__":
    main()
