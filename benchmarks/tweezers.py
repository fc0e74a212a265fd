"""The optical tweezers run of Sec. 5.1 (scenes/optical_tweezers.toml: p = 3, 10 x 10 graded knots, 16 steps to
200 pN) in one process: wall time against the 15 s goal, shell assembly time per Newton iteration, Newton
iterations per step, peak memory and the axial diameter at 200 pN.

`.venv/bin/python -m benchmarks.tweezers [--quick] [--repeat N]` runs coupling.mechanics.run_tweezers in-process
N times (3 in full mode) and writes benchmarks/out/tweezers.json with the medians. The assembly is timed by wrapping
ShellEnergy.residual_and_tangent, so the calls with the tangent (one per Newton iteration) and those without (line
search) are counted apart.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks import OUT, ROOT, command_line, median, write_report  # noqa: E402
from coupling.mechanics import PAPER_AXIAL_200PN, run_tweezers  # noqa: E402
from coupling.scene import load_scene  # noqa: E402
from shell_iga.assembly import ShellEnergy  # noqa: E402

SCENE = ROOT / "scenes" / "optical_tweezers.toml"
GOAL_WALL_S = 15.0
# uniform knots: the scene's grading is tuned for its own p = 3, 10 x 10 net and does not fit p = 2, 8 x 8
QUICK = ["discretization.degree=2", "discretization.ctrl_per_dir=8", "discretization.grading_ratio=1",
         "tweezers.steps=3", "tweezers.force_pN=60"]


class AssemblyClock:
    """Wall time and count of ShellEnergy.residual_and_tangent calls, split by with_tangent, while installed."""

    def __init__(self):
        self.seconds = {True: 0.0, False: 0.0}
        self.calls = {True: 0, False: 0}
        self._original = None

    def __enter__(self):
        original = self._original = ShellEnergy.residual_and_tangent

        def timed(shell, x_ctrl, with_tangent=True, *args, **kwargs):
            t0 = time.perf_counter()
            result = original(shell, x_ctrl, with_tangent, *args, **kwargs)
            self.seconds[bool(with_tangent)] += time.perf_counter() - t0
            self.calls[bool(with_tangent)] += 1
            return result

        ShellEnergy.residual_and_tangent = timed
        return self

    def __exit__(self, *exc):
        ShellEnergy.residual_and_tangent = self._original


def one_run(scene: dict) -> dict:
    with tempfile.TemporaryDirectory() as tmp, AssemblyClock() as clock:
        t0, c0 = time.perf_counter(), time.process_time()
        output = run_tweezers(scene, Path(tmp), verbose=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = output.steps
    newton = [s["newton_iterations"] for s in steps]
    return {"wall_s": wall, "cpu_s": cpu, "newton_iterations_per_step": newton,
            "newton_iterations_total": sum(newton), "step_wall_s": [s["wall_s"] for s in steps],
            "tangent_calls": clock.calls[True], "residual_only_calls": clock.calls[False],
            "assembly_with_tangent_s": clock.seconds[True], "assembly_residual_only_s": clock.seconds[False],
            # per Newton iteration: the tangent assembly plus that iteration's share of line-search residuals
            "assembly_per_newton_iteration_s": (clock.seconds[True] + clock.seconds[False]) / max(sum(newton), 1),
            "tangent_assembly_per_call_s": clock.seconds[True] / max(clock.calls[True], 1),
            "final_load_pN": steps[-1]["load"], "axial_um": steps[-1]["axial_um"],
            "transverse_um": steps[-1]["transverse_um"], "polar_um": steps[-1]["polar_um"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.tweezers", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="p = 2, 8 x 8, 3 steps to 60 pN, one run (CI smoke test)")
    p.add_argument("--repeat", type=int, default=None, help="runs to take the median of (3; quick 1)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    repeat = args.repeat if args.repeat is not None else (1 if args.quick else 3)
    if repeat < 1:
        raise ValueError(f"--repeat = {repeat}: must be >= 1")
    out = args.out or OUT / ("tweezers_quick.json" if args.quick else "tweezers.json")
    scene = load_scene(SCENE, QUICK if args.quick else [])

    rss_before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    runs = [one_run(scene) for _ in range(repeat)]
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # Linux: KiB

    keys = ("wall_s", "cpu_s", "assembly_per_newton_iteration_s", "tangent_assembly_per_call_s",
            "assembly_with_tangent_s", "assembly_residual_only_s", "newton_iterations_total")
    med = {k: median([r[k] for r in runs]) for k in keys}
    last = runs[-1]
    wall = med["wall_s"]
    report = {
        "case": {"scene": "scenes/optical_tweezers.toml", "overrides": QUICK if args.quick else [],
                 "degree": scene["discretization"]["degree"], "ctrl_per_dir": scene["discretization"]["ctrl_per_dir"],
                 "steps": scene["tweezers"]["steps"], "force_pN": scene["tweezers"]["force_pN"], "repeat": repeat},
        "median": med,
        "newton_iterations_per_step": last["newton_iterations_per_step"],
        "newton_iterations_per_step_mean": med["newton_iterations_total"] / scene["tweezers"]["steps"],
        "peak_memory_MiB": peak_kib / 1024, "memory_after_imports_MiB": rss_before_kib / 1024,
        "axial_um": last["axial_um"], "transverse_um": last["transverse_um"], "polar_um": last["polar_um"],
        "final_load_pN": last["final_load_pN"],
        "goal": {"wall_s": GOAL_WALL_S, "met": wall <= GOAL_WALL_S},
        "ratios": {"wall_over_goal": wall / GOAL_WALL_S,
                   "assembly_share_of_wall": (med["assembly_with_tangent_s"] + med["assembly_residual_only_s"]) / wall},
        "runs": runs,
    }
    if last["final_load_pN"] == 200.0:  # the paper's value belongs to the full scene only
        report["paper_axial_200pN_um_quoted"] = PAPER_AXIAL_200PN
        report["ratios"]["axial_over_paper"] = last["axial_um"] / PAPER_AXIAL_200PN
    write_report(out, report, command_line("benchmarks.tweezers", argv))
    print(f"[tweezers] wall {wall:.2f} s (goal {GOAL_WALL_S:g} s), assembly/Newton iteration "
          f"{1e3 * med['assembly_per_newton_iteration_s']:.1f} ms, Newton {med['newton_iterations_total']:.0f} "
          f"iterations, peak {peak_kib / 1024:.0f} MiB, axial {last['axial_um']:.3f} um at "
          f"{last['final_load_pN']:g} pN -> {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
