"""The spectrum's two ways to a coupled state at frequency f and voltage V: its own voltage ramp from rest (what
studies.spectrum runs, electric.steps = studies.spectrum.RAMP_STEPS), or continuation in frequency, Algorithm 1 at
V started from the converged state of a neighbouring frequency. Same scene, one rank, in this process.

`.venv/bin/python -m benchmarks.spectrum_continuation [--base 1e6] [--to 3.16e5 3.16e6] [--voltage 1] [--set ...]`
ramps at the base frequency, then at each target frequency both ramps and continues from the base state, and writes
benchmarks/out/spectrum_continuation.json: wall time, fixed-point and Newton iterations of each, and the relative
differences of the final diameters and force between the two. `--chain` instead sweeps the spectrum's frequencies
(studies.spectrum.FREQUENCIES) as continuation would: a ramp at the first, then each from the one before, one
after the other; with `--reference spectrum.csv` its states are compared with that spectrum's coupled rows.
"""
from __future__ import annotations

import argparse
import csv
import time

import numpy as np

from benchmarks import OUT, command_line, write_report
from coupling import api
from studies import spectrum
from coupling.scheme import CoupledRun, _loads
from coupling.model import state_record

FINAL = ("axial_um", "transverse_um", "polar_um", "force_z_half_pN")


def scene_at(frequency: float, voltage: float, overrides) -> dict:
    return api.load_scene(spectrum.SCENE_FILES["coupled"], [
        f"electric.voltage_V={voltage}", f"electric.steps={spectrum.RAMP_STEPS}", f"electric.frequency_Hz={frequency}",
        *overrides])


def _record(run: CoupledRun, a, field, wall, iterations, newton) -> dict:
    return {**{k: v for k, v in state_record(run.model, 1, 0.0, a).items() if k in FINAL[:3]},
            "force_z_half_pN": field.force_z_half(), "wall_s": wall, "fixed_point_iterations": iterations,
            "newton_iterations": newton}


def ramp(scene: dict) -> tuple[dict, np.ndarray]:
    """From rest through the scene's voltage steps, as coupling.run does."""
    t0, run = time.perf_counter(), CoupledRun(scene)
    a, v, iterations, newton = np.zeros(run.model.n_dof), 0.0, 0, 0
    for target in _loads(scene):
        a, field, work = run.advance(v, target, a)
        v, iterations, newton = target, iterations + work["fixed_point_iterations"], newton + work["newton_iterations"]
    return _record(run, a, field, time.perf_counter() - t0, iterations, newton), a


def continuation(scene: dict, start: np.ndarray) -> tuple[dict, np.ndarray]:
    """Algorithm 1 at the scene's voltage from another frequency's equilibrium (a new mesh: the run's first); the
    record and the state reached (start itself if it failed)."""
    t0, run = time.perf_counter(), CoupledRun(scene)
    fp = run.fixed_point(scene["electric"]["voltage_V"], start)
    if not fp.converged:
        return {"converged": False, "reason": fp.reason, "wall_s": time.perf_counter() - t0}, start
    return _record(run, fp.a, fp.field, time.perf_counter() - t0, fp.iterations, fp.newton_iterations), fp.a


def chain(voltage: float, overrides, reference: str | None) -> dict:
    """The spectrum's frequencies by continuation, one after the other from a ramp at the first."""
    t0 = time.perf_counter()
    first, a = ramp(scene_at(spectrum.FREQUENCIES[0], voltage, overrides))
    records = [{"frequency_Hz": spectrum.FREQUENCIES[0], **first}]
    for f in spectrum.FREQUENCIES[1:]:
        record, a = continuation(scene_at(f, voltage, overrides), a)
        records.append({"frequency_Hz": f, **record})
        print(f"f = {f:.3g} Hz  continuation {record['wall_s']:.1f} s "
              f"({record.get('fixed_point_iterations', 'failed')} it)", flush=True)
    report = {"wall_s": time.perf_counter() - t0, "runs": records}
    if reference:
        with open(reference) as fh:
            rows = {float(r["frequency_Hz"]): r for r in csv.DictReader(fh) if r["part"] == "coupled"}
        report["max_relative_diff_to_reference"] = max(
            abs(r[k] / float(rows[r["frequency_Hz"]][k]) - 1) for r in records if all(k in r for k in FINAL) for k in FINAL)
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.spectrum_continuation", description=__doc__.splitlines()[0])
    p.add_argument("--base", type=float, default=1e6)
    p.add_argument("--to", type=float, nargs="+", default=[3.16e5, 3.16e6])
    p.add_argument("--voltage", type=float, default=1.0)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--chain", action="store_true", help="sweep the spectrum's frequencies by continuation")
    p.add_argument("--reference", help="with --chain: a spectrum.csv to compare the states with")
    p.add_argument("--out", default=str(OUT / "spectrum_continuation.json"))
    args = p.parse_args(argv)
    if args.chain:
        report = chain(args.voltage, args.set, args.reference)
        print(f"chain: {len(report['runs'])} frequencies in {report['wall_s']:.1f} s", flush=True)
        write_report(args.out, {"chain": report}, command_line("benchmarks.spectrum_continuation", argv))
        return 0
    base, a0 = ramp(scene_at(args.base, args.voltage, args.set))
    cases = []
    for f in args.to:
        scene = scene_at(f, args.voltage, args.set)
        by_ramp, _ = ramp(scene)
        by_continuation, _ = continuation(scene, a0)
        diff = {k: by_continuation[k] / by_ramp[k] - 1 for k in FINAL if k in by_continuation}
        cases.append({"frequency_Hz": f, "ramp": by_ramp, "continuation": by_continuation, "relative_diff": diff,
                      "wall_ratio_continuation_over_ramp": by_continuation["wall_s"] / by_ramp["wall_s"]})
        print(f"f = {f:.3g} Hz  ramp {by_ramp['wall_s']:.1f} s ({by_ramp['fixed_point_iterations']} it)  "
              f"continuation {by_continuation['wall_s']:.1f} s ({by_continuation.get('fixed_point_iterations')} it)  "
              f"max diff {max(map(abs, diff.values()), default=float('nan')):.2e}", flush=True)
    write_report(args.out, {"base_frequency_Hz": args.base, "base": base, "cases": cases},
                 command_line("benchmarks.spectrum_continuation", argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
