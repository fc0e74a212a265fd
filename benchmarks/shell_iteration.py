"""CPU seconds per Newton iteration of the IGA shell, split into its parts, on the tweezers scene's load path.

The tweezers scene (scenes/optical_tweezers.toml, traction contact; --set changes it) is built as `coupling.run`
builds it and its 16 load steps are followed in-process by shell_iga.newton.follow_load_path, with the shell's
entry points wrapped in CPU timers (time.process_time): the tangent assembly (ShellEnergy.residual_and_tangent with
the tangent), the residual-only assemblies and energies of the line search and predictor, the feasibility test,
main's reduction T^T K T (ShellModel._reduce_matrix, within the tangent's assembly since docs/shell_cost.md), the
factorisation (TangentSolver) and its solves; `rest` is the load path's CPU outside them (Newton's and the line
search's vector algebra, Python). Per iteration = part / factorisations; process_time counts every thread of the
process, so each part's wall seconds (perf_counter) are kept beside, and the tangent's CPU on the calling thread
(thread_time; the rest of it is the second thread's). `--profile` adds cProfile's split
(process_time) of the shell_iga functions. `--threads 1 2` times each net with ShellEnergy.threads 1 and then 2
(interleaved, `--repeat` rounds of all nets and thread counts; a checkout without the attribute ignores it).

`.venv/bin/python benchmarks/shell_iteration.py [--ctrl 10 24 40] [--set key=value ...] [--steps N] [--profile]
[--threads N ...] [--repeat R]` prints one line per run and writes benchmarks/out/shell_iteration.json. Run with
another checkout's Python from that checkout (cd DIR && DIR/.venv/bin/python /path/to/this/script) to time its
shell_iga: the script adds no path of its own, and wraps only the names the checkout has. OPENBLAS_NUM_THREADS=1, as coupling.run sets.
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from coupling.mechanics import iga_tweezers_setup  # noqa: E402
from coupling.model import newton_options  # noqa: E402
from coupling.scene import load_scene, typed  # noqa: E402
from shell_iga import assembly, model as shell_model, newton  # noqa: E402

PARTS = {  # part: (class, method)
    "feasible": (assembly.ShellEnergy, "max_stretch_ratio"),
    "energy": (assembly.ShellEnergy, "energy"),
    "reduce": (shell_model.ShellModel, "_reduce_matrix"),
    "factorise": (newton.TangentSolver, "__init__"),
    "solve": (newton.TangentSolver, "solve"),
}


class Timers:
    def __init__(self):
        self.cpu, self.wall, self.own, self.calls = {}, {}, {}, {}

    def add(self, part, seconds, wall, own=None):
        self.cpu[part] = self.cpu.get(part, 0.0) + seconds
        self.wall[part] = self.wall.get(part, 0.0) + wall
        self.own[part] = self.own.get(part, 0.0) + (seconds if own is None else own)
        self.calls[part] = self.calls.get(part, 0) + 1

    def install(self):
        undo = []
        for part, (cls, name) in PARTS.items():
            inner = getattr(cls, name, None)
            if inner is None:  # main's T^T K T (ShellModel._reduce_matrix) is within the tangent's assembly here
                continue

            def make(inner=inner, part=part):
                def timed(*args, **kwargs):
                    t0, w0 = time.process_time(), time.perf_counter()
                    try:
                        return inner(*args, **kwargs)
                    finally:
                        self.add(part, time.process_time() - t0, time.perf_counter() - w0)
                return timed
            setattr(cls, name, make())
            undo.append((cls, name, inner))
        inner = assembly.ShellEnergy.residual_and_tangent

        def assembled(shell, x, with_tangent=True, *args, **kwargs):
            t0, w0, o0 = time.process_time(), time.perf_counter(), time.thread_time()
            try:
                return inner(shell, x, with_tangent, *args, **kwargs)
            finally:
                self.add("tangent" if with_tangent else "residual", time.process_time() - t0,
                         time.perf_counter() - w0, time.thread_time() - o0)
        assembly.ShellEnergy.residual_and_tangent = assembled
        undo.append((assembly.ShellEnergy, "residual_and_tangent", inner))
        return undo


def measure(overrides, steps=None, profile=False, threads=None):
    scene = typed(load_scene("scenes/optical_tweezers.toml", overrides))
    model, _, _, resolution = iga_tweezers_setup(scene)
    if threads is not None and hasattr(model.shell, "threads"):
        model.shell.threads = threads
    tw = scene.tweezers
    n_steps = steps or tw.steps
    loads = np.linspace(0.0, tw.force_pN, tw.steps + 1)[1:n_steps + 1]
    options, max_cuts = newton_options(scene)
    timers = Timers()
    undo = timers.install()
    profiler = cProfile.Profile(time.process_time) if profile else None
    try:
        t0, w0 = time.process_time(), time.perf_counter()
        if profiler:
            profiler.enable()
        results = newton.follow_load_path(model, np.zeros(model.n_dof), loads, options=options, max_cuts=max_cuts)
        if profiler:
            profiler.disable()
        cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    finally:
        for cls, name, inner in undo:
            setattr(cls, name, inner)
    iterations = timers.calls.get("factorise", 0)
    parts = dict(timers.cpu)
    parts["rest"] = cpu - sum(parts.values())
    walls = dict(timers.wall)
    walls["rest"] = wall - sum(walls.values())
    record = {
        "overrides": list(overrides), "resolution": resolution, "n_dof": int(model.n_dof),
        "n_points": int(len(model.shell.weight)), "steps": n_steps, "iterations": iterations,
        "axial_um": float(model.diameters(results[-1][1]).axial), "cpu_s": cpu, "wall_s": wall,
        "threads": getattr(model.shell, "threads", 1),
        "cpu_per_iteration_ms": 1e3 * cpu / iterations, "wall_per_iteration_ms": 1e3 * wall / iterations,
        "parts_per_iteration_ms": {k: 1e3 * v / iterations for k, v in parts.items()},
        "parts_wall_per_iteration_ms": {k: 1e3 * v / iterations for k, v in walls.items()},
        "tangent_calling_thread_ms": 1e3 * timers.own.get("tangent", 0.0) / iterations,
        "calls_per_iteration": {k: v / iterations for k, v in timers.calls.items()},
        "load_average": list(os.getloadavg()),
    }
    if profiler:
        stats = pstats.Stats(profiler)
        rows = []
        for (file, line, name), (_, ncalls, tottime, cumtime, _) in stats.stats.items():
            if "shell_iga" in file or "newton" in file:
                rows.append((f"{Path(file).stem}.{name}", ncalls, 1e3 * tottime / iterations,
                             1e3 * cumtime / iterations))
        record["profile_per_iteration_ms"] = sorted(rows, key=lambda r: -r[3])[:40]
    return record


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ctrl", type=int, nargs="+", default=[10, 24, 40])
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--steps", type=int, default=None, help="the first N load steps only")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--threads", type=int, nargs="+", default=[None], help="ShellEnergy.threads, each in turn")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of all nets and thread counts")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/shell_iteration.json"))
    args = parser.parse_args(argv)
    records = []
    for n, threads in [(n, t) for _ in range(args.repeat) for n in args.ctrl for t in args.threads]:
        rec = measure([*args.overrides, f"discretization.ctrl_per_dir={n}"], args.steps, args.profile, threads)
        records.append(rec)
        split = "  ".join(f"{k} {v:.1f}/{rec['parts_wall_per_iteration_ms'][k]:.1f}"
                          for k, v in rec["parts_per_iteration_ms"].items())
        print(f"{rec['resolution']:14s} threads {rec['threads']}  iterations {rec['iterations']:4d}  cpu "
              f"{rec['cpu_s']:7.2f} s  wall {rec['wall_s']:7.2f} s  {rec['cpu_per_iteration_ms']:6.1f} / "
              f"{rec['wall_per_iteration_ms']:6.1f} ms/it cpu/wall  [{split}]  tangent on the calling thread "
              f"{rec['tangent_calling_thread_ms']:.1f}  axial {rec['axial_um']:.12f}  "
              f"load {rec['load_average'][0]:.2f}", flush=True)
        if args.profile:
            for name, ncalls, tot, cum in rec["profile_per_iteration_ms"]:
                print(f"    {name:45s} {ncalls:7d}  tot {tot:7.2f}  cum {cum:7.2f} ms/it")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"records": records, "source": newton.__file__}, indent=2) + "\n")


if __name__ == "__main__":
    main()
