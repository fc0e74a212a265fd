"""`python -m studies.spectrum [--quick] [--out DIR] [--voltage V] [--frequencies F,F,...] [--set KEY=VALUE]
[--parts sphere,field,coupled] [--ranks N] [--executor E] [--workers N] [--timeout S]`: the deformation spectrum.

For every frequency, three independent runs (coupling.executors.run_all):
- `coupled`: scenes/electrodeformation.toml at the voltage, its own voltage ramp (electric.steps), the equilibrium's
  axial, transverse and polar diameters, the deformation index (axial - transverse) / (axial + transverse), the
  half-cell force and the transmembrane potential |[[Phi]]| at the cell's ends (the membrane's tip on the z axis);
- `field`: scenes/rbc_field.toml, the cell at rest at the same voltage: force and tip potential;
- `sphere`: scenes/sphere_field.toml (uniform field 1e5 V/m) beside the exact single-shell sphere
  (field_fem.sphere): FEM force, exact force and their relative difference, the check a reader can trust.
`--set` overrides go to the coupled and the field scenes (the resolution: shell and field keys; the defaults are the
electrodeformation scene's). Output in --out (default results/spectrum): spectrum.csv (one row per run),
spectrum.json (the options, the rows, the membrane and media relaxation frequencies), spectrum.png, runs/<label>/.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# Same reason as coupling.run: the shell gains nothing from BLAS threads. Before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from coupling import api  # noqa: E402
from coupling.errors import RunFailed  # noqa: E402
from coupling.executors import make_executor, run_all  # noqa: E402
from coupling.scene import SceneError, parse_override, typed  # noqa: E402
from coupling.run import INPUT_ERROR, _Parser  # noqa: E402
from studies.crosscheck import read_membrane  # noqa: E402
from studies.table import RunTable  # noqa: E402

SCENES = api.ROOT / "scenes"
SCENE_FILES = {"coupled": SCENES / "electrodeformation.toml", "field": SCENES / "rbc_field.toml",
               "sphere": SCENES / "sphere_field.toml"}
PARTS = ("sphere", "field", "coupled")
FREQUENCIES = tuple(float(f) for f in np.logspace(4, 8, 9))  # 10 kHz to 100 MHz, two per decade
QUICK_FREQUENCIES = (1e5, 1e7)  # either side of the force's sign change near 200 kHz
# Voltage steps of each coupled ramp: one. At 1 V, 500 kHz (mpirun -n 2, p = 3, 24 x 24, P2 0.4 um) 1, 2 and 4 steps
# ended within 6e-5 of each other (axial 9.21203 / 9.21200 / 9.21192 um, force 31.552 / 31.548 / 31.547 pN) after 4,
# 6 and 9 fixed-point iterations, 30 / 46 / 206 s wall (load 5-8). A step whose fixed point fails is halved anyway.
RAMP_STEPS = 1
# The quick variant: the coarse meshes of the study's quick electro run (studies.refinement.electro_specs).
QUICK_SHELL = ("discretization.degree=2", "discretization.ctrl_per_dir=8")
QUICK_FIELD = ("field_mesh.element='P1'", "field_mesh.membrane_size_um=0.8", "field_mesh.geometry_order=1",
               "field_mesh.max_size_um=5.0")
QUICK_SPHERE = ("field_mesh.element='P1'", "field_mesh.membrane_size_um=1.0", "field_mesh.geometry_order=1")
SWEPT = {"electric.frequency_Hz": "--frequencies", "electric.voltage_V": "--voltage"}
NO_SURFACES = ("output.surface_samples_per_element=0",)  # ParaView files nobody opens in a sweep
COLUMNS = ("part", "label", "status", "message", "frequency_Hz", "load", "axial_um", "transverse_um", "polar_um",
           "deformation_index", "force_z_half_pN", "tip_jump_V", "tip_jump_phase_deg", "tip_offset_um",
           "exact_force_z_half_pN", "force_rel_diff", "exact_tip_jump_V", "traction_rel_l2", "steps",
           "fixed_point_iterations", "field_n_dof", "ranks", "wall_s", "folder")
NAN = float("nan")


@dataclass(frozen=True)
class Job:
    """One run of the spectrum: a part (its scene file is SCENE_FILES[part]) at a frequency, with its overrides,
    folder and ranks; picklable, for any executor."""

    part: str
    frequency: float
    overrides: tuple[str, ...]
    folder: str
    ranks: int = 1
    timeout_s: float | None = None
    label: str = ""


def run_label(part: str, frequency: float) -> str:
    return f"{part}_f{frequency:.3g}".replace("+", "")


def field_overrides(overrides) -> tuple[str, ...]:
    """The overrides the field-only scene reads: a mechanics key (material, solver, coupling...) is the coupled
    run's alone; a key that neither reads is kept, so that the field scene rejects it by name."""
    coupled, fixed = (api.load_scene(SCENE_FILES[p]) for p in ("coupled", "field"))

    def reads(scene, text):
        section, key, _ = parse_override(text)
        return key in scene.get(section, {})

    return tuple(o for o in overrides if reads(fixed, o) or not reads(coupled, o))


def jobs_for(out: Path, frequencies, voltage: float, overrides=(), parts=PARTS, quick=False, ranks=1,
             timeout_s=None) -> list[Job]:
    """The runs of the spectrum, cheap parts first (so their rows appear while the coupled runs go on)."""
    common = {"coupled": (f"electric.voltage_V={voltage}", f"electric.steps={RAMP_STEPS}")
              + ((QUICK_SHELL + QUICK_FIELD) if quick else ()) + tuple(overrides),
              "field": (f"electric.voltage_V={voltage}",) + ((QUICK_SHELL + QUICK_FIELD) if quick else ())
              + field_overrides(overrides),
              "sphere": QUICK_SPHERE if quick else ()}
    jobs = []
    for part in (p for p in PARTS if p in parts):
        for f in frequencies:
            name = run_label(part, f)
            jobs.append(Job(part, f, NO_SURFACES + (f"electric.frequency_Hz={f!r}",) + common[part],
                            str(out / "runs" / name), ranks if part == "coupled" else 1, timeout_s, name))
    return jobs


def check_jobs(jobs: list[Job]) -> None:
    """Every job's scene resolves (a bad --set fails here, before any run, naming the key)."""
    for job in jobs:
        api.load_scene(SCENE_FILES[job.part], job.overrides)


def run_job(job: Job) -> dict:
    """One run, in this process on one rank (api.run) or under mpirun (api.launch); a failed run becomes a row."""
    scene = api.load_scene(SCENE_FILES[job.part], job.overrides)
    t0, message = time.perf_counter(), ""
    try:
        if job.ranks == 1:
            api.run(scene, job.folder, overwrite=True)
        else:
            message = api.launch_failure(api.launch(SCENE_FILES[job.part], job.folder, job.overrides,
                                                    ranks=job.ranks, timeout_s=job.timeout_s))
    except subprocess.TimeoutExpired:
        message = f"timeout after {job.timeout_s:g} s"
    except (RunFailed, SceneError) as err:  # the model's failures (a step, a mesh, a refused row): the spectrum
        # goes on without this point; a programming error is raised
        message = f"{type(err).__name__}: {err}".splitlines()[0]
    wall = time.perf_counter() - t0
    return row(job, scene, wall, message)


def row(job: Job, scene: dict, wall: float, message: str = "") -> dict:
    """The table row of a finished (or failed) run, read from its folder."""
    r = {k: NAN for k in COLUMNS} | {"part": job.part, "label": job.label, "frequency_Hz": job.frequency,
                                     "ranks": job.ranks, "wall_s": wall, "folder": job.folder, "message": message}
    try:
        res = api.Results.load(job.folder)
    except FileNotFoundError as err:
        return r | {"status": "failed", "message": message or str(err)}
    if not res.complete:
        return r | {"status": "failed", "message": message or res.stopped or "incomplete"}
    last = res.final
    r |= {"status": "ok" if not message else "failed", "load": last["load"],
          "force_z_half_pN": last["force_z_half_pN"], "steps": len(res.steps),
          "field_n_dof": res.data.get("field", {}).get("n_dof", NAN)}
    r |= tip_jump(Path(job.folder) / f"membrane_{last['step']:03d}.csv")
    if job.part == "coupled":
        a, t = last["axial_um"], last["transverse_um"]
        r |= {"axial_um": a, "transverse_um": t, "polar_um": last["polar_um"], "deformation_index": (a - t) / (a + t),
              "fixed_point_iterations": sum(s["fixed_point_iterations"] for s in res.steps)}
    if job.part == "sphere":
        from coupling.fields.interface import exact_sphere

        exact = exact_sphere(scene, last["load"])
        f_exact = exact.force_z_half()
        r |= {"exact_force_z_half_pN": f_exact, "force_rel_diff": last["force_z_half_pN"] / f_exact - 1,
              "exact_tip_jump_V": float(abs(exact.jump(np.array([[0.0, 0.0, exact.radius]]))[0])),
              "traction_rel_l2": last["traction_rel_l2"]}
    return r


def tip_jump(path: Path) -> dict:
    """|[[Phi]]| and its phase at the membrane sample nearest the z axis (the cell's end), and that sample's
    distance from the axis. Near the tip the jump varies as cos(theta) (exactly so on the sphere), flat to second
    order: the default shell's nearest sample is 0.022 um off the axis (1 V, 500 kHz), and the six nearest, out to
    0.14 um, spread by 0.4 % (the FEM jump's mesh-scale noise, not the angle)."""
    samples = read_membrane(path)
    rho = np.hypot(samples["points"][:, 0], samples["points"][:, 1])
    k = int(np.argmin(rho))
    jump = complex(samples["jump"][k])
    return {"tip_jump_V": abs(jump), "tip_jump_phase_deg": math.degrees(np.angle(jump)), "tip_offset_um": rho[k]}


def relaxations(scene) -> dict:
    """The frequencies (Hz) that shape the spectrum, from a scene's media and cell radius (docs/spectrum/README.md):
    the single-shell membrane charging f_m = 1 / (2 pi tau_m), tau_m = a C (1/sigma_in + 1/(2 sigma_out)); the
    media's own charge relaxations sigma / (2 pi eps); the Maxwell-Wagner relaxation of the membrane-less sphere,
    (sigma_in + 2 sigma_out) / (2 pi eps0 (eps_in + 2 eps_out)); and the electrodes' double layers in series with
    the gap d = 2 Lz: f_e = 2 sigma_out / (2 pi C_e d) (the voltage reaches the medium only above it)."""
    from field_fem.units import VACUUM_PERMITTIVITY as eps0

    s = typed(scene)
    e, a = s.electric, s.geometry.radius_um * 1e-6
    s1, s2, c = e.sigma_in_S_per_m, e.sigma_out_S_per_m, e.membrane_C_F_per_m2
    tau_m = a * c * (1 / s1 + 1 / (2 * s2))
    out = {"radius_um": a * 1e6, "tau_m_s": tau_m, "f_membrane_Hz": 1 / (2 * math.pi * tau_m),
           "f_inside_Hz": s1 / (2 * math.pi * eps0 * e.eps_in),
           "f_outside_Hz": s2 / (2 * math.pi * eps0 * e.eps_out),
           "f_maxwell_wagner_Hz": (s1 + 2 * s2) / (2 * math.pi * eps0 * (e.eps_in + 2 * e.eps_out))}
    if e.applied == "electrodes":
        gap = 2 * s.field_mesh.box_um[2] * 1e-6
        out["f_electrodes_Hz"] = 2 * s2 / (2 * math.pi * e.electrode_C_F_per_m2 * gap)
    return out


def charging_frequency(rows: list[dict], part: str, scales: dict) -> float:
    """The f_c of |[[Phi]]_tip| = J0 / sqrt(1 + (f / f_c)^2), the single-shell law of a charging membrane, fitted
    (log least squares) to a part's tip potentials between 3 f_electrodes and f_outside / 3, where neither the
    electrodes' double layers nor the medium's own relaxation act much; NaN with fewer than three such points.
    On the exact sphere's values at the spectrum's frequencies it gives 338.3 kHz for f_m = 339.2 kHz (with the
    upper bound f_outside: 374 kHz, the medium's displacement current already bending the curve)."""
    from scipy.optimize import curve_fit

    low, high = 3 * scales.get("f_electrodes_Hz", 0.0), scales["f_outside_Hz"] / 3
    points = [(r["frequency_Hz"], r["tip_jump_V"]) for r in rows if r["part"] == part and r["status"] == "ok"
              and low <= r["frequency_Hz"] <= high]
    if len(points) < 3:
        return NAN
    f, jump = np.array(points).T

    def law(f, log_j0, log_fc):
        return log_j0 - 0.5 * np.log1p((f / np.exp(log_fc)) ** 2)

    (_, log_fc), _ = curve_fit(law, f, np.log(jump), p0=(np.log(jump.max()), np.log(scales["f_membrane_Hz"])))
    return float(np.exp(log_fc))


def spectrum_table(out: Path, options: dict, relaxations: dict) -> RunTable:
    """spectrum.csv and spectrum.json, rewritten as each run finishes (rows sorted by part and frequency)."""
    return RunTable(out, "spectrum", COLUMNS, {"options": options, "relaxations": relaxations}, "rows", "totals",
                    order=lambda r: (PARTS.index(r["part"]), r["frequency_Hz"]))


SHOWN = (("axial_um", "axial"), ("transverse_um", "transverse"), ("deformation_index", "DI"),
         ("force_z_half_pN", "F_z"), ("tip_jump_V", "tip jump"), ("force_rel_diff", "F/F_exact-1"))


def progress(r: dict) -> str:
    values = "  ".join(f"{name} {r[k]:.4g}" for k, name in SHOWN if isinstance(r[k], float) and math.isfinite(r[k]))
    return (f"[spectrum] {r['label']:20s} {r['status']:6s} {values}  wall {r['wall_s']:6.1f} s"
            + (f"  {r['message']}" if r["message"] else ""))


def run_spectrum(out: Path, frequencies=FREQUENCIES, voltage: float = 1.0, overrides=(), parts=PARTS,
                 quick: bool = False, ranks: int = 1, executor: str = "process", workers: int | None = None,
                 timeout_s: float | None = None, log=print) -> list[dict]:
    """Every run of the spectrum into `out`; returns the rows (also in spectrum.csv / .json, plotted)."""
    from studies.spectrum_plot import plot_spectrum

    frequencies = check_frequencies(frequencies)
    if not (math.isfinite(voltage) and voltage > 0):
        raise SceneError(f"--voltage = {voltage!r}: must be a positive finite number of volts")
    if ranks < 1:
        raise SceneError(f"--ranks = {ranks!r}: must be >= 1")
    if workers is not None and workers < 1:
        raise SceneError(f"--workers = {workers!r}: must be >= 1")
    for text in overrides:  # the sweep sets these itself; a --set of them would silently win over it
        section, key, _ = parse_override(text)
        if f"{section}.{key}" in SWEPT:
            raise SceneError(f"--set {text!r}: {SWEPT[f'{section}.{key}']} sets {section}.{key}")
    for part in parts:
        if part not in PARTS:
            raise SceneError(f"--parts = {part!r}: must be among {', '.join(PARTS)}")
    jobs = jobs_for(out, frequencies, voltage, overrides, parts, quick, ranks, timeout_s)
    check_jobs(jobs)
    out.mkdir(parents=True, exist_ok=True)
    options = {"voltage_V": voltage, "frequencies_Hz": list(frequencies), "overrides": list(overrides),
               "parts": list(parts), "quick": quick, "ranks": ranks, "executor": executor, "workers": workers}
    # the media are the scenes' (an override of electric.sigma_* changes them): the cell's from the coupled scene
    scales = {"cell": relaxations(api.load_scene(SCENE_FILES["coupled"], list(overrides))),
              "sphere": relaxations(api.load_scene(SCENE_FILES["sphere"]))}
    table = spectrum_table(out, options, scales)
    t0 = time.perf_counter()

    def done(i, r):
        table.add(r)
        log(progress(r))

    with make_executor(executor, workers) as pool:
        run_all(pool, run_job, jobs, on_done=done)
    wall = time.perf_counter() - t0
    totals = {"wall_s": wall, "runs_wall_s": {p: sum(r["wall_s"] for r in table.rows if r["part"] == p)
                                              for p in parts},
              "tip_charging_Hz": {p: charging_frequency(table.rows, p, scales["sphere" if p == "sphere" else "cell"])
                                  for p in parts}}
    table.write(totals)
    plot_spectrum(out / "spectrum.png", table.rows, scales["cell"], exact_sphere_curve(frequencies))
    log(f"[spectrum] {len(jobs)} runs in {wall:.1f} s wall -> {out}")
    return table.rows


def exact_sphere_curve(frequencies, points: int = 200) -> tuple[np.ndarray, list[float]]:
    """The exact sphere scene's half-cell force on a fine log grid over the frequencies' span."""
    from coupling.fields.interface import exact_sphere

    grid = np.geomspace(min(frequencies), max(frequencies), points)
    scene = api.load_scene(SCENE_FILES["sphere"])
    forces = []
    for f in grid:
        scene["electric"]["frequency_Hz"] = float(f)
        forces.append(exact_sphere(scene, scene["electric"]["field_V_per_m"]).force_z_half())
    return grid, forces


def check_frequencies(frequencies) -> tuple[float, ...]:
    values = tuple(float(f) for f in frequencies)
    if not values or any(not (math.isfinite(f) and f > 0) for f in values):
        raise SceneError(f"--frequencies = {','.join(map(str, frequencies))}: must be positive finite numbers (Hz)")
    return values


def _frequency_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(f) for f in text.split(","))
    except ValueError:
        raise SceneError(f"--frequencies = {text!r}: must be comma-separated numbers (Hz), e.g. 1e4,1e5") from None


def add_options(p: argparse.ArgumentParser, engine: bool = True) -> None:
    """The options the spectrum's CLI and the study's `--only spectrum` share (engine=False: the caller has its
    own --executor and --workers, as the study)."""
    p.add_argument("--voltage", type=float, default=1.0, help="top electrode voltage [V] (default 1)")
    p.add_argument("--frequencies", type=str, default=None,
                   help="comma-separated frequencies [Hz] (default 9 log-spaced, 1e4..1e8; --quick: 1e5,1e7)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the coupled and field scenes (repeatable), e.g. discretization.ctrl_per_dir=12")
    p.add_argument("--parts", type=str, default=",".join(PARTS), help="which runs: sphere,field,coupled (default all)")
    p.add_argument("--ranks", type=int, default=1,
                   help="ranks per coupled run: 1 in the worker's process (default), N under mpirun -n N")
    if engine:
        p.add_argument("--executor", default="process", help="serial, process (default), mpi, dask:ADDRESS, "
                       "module:callable (coupling.executors)")
        p.add_argument("--workers", type=int, default=None, help="executor size (default: the engine's)")


def run_from_args(args, out: Path, quick: bool, timeout_s: float | None) -> list[dict]:
    """run_spectrum from the parsed options of add_options."""
    frequencies = _frequency_list(args.frequencies) if args.frequencies else (QUICK_FREQUENCIES if quick
                                                                              else FREQUENCIES)
    return run_spectrum(out, frequencies, args.voltage, tuple(args.set), tuple(args.parts.split(",")), quick,
                        args.ranks, args.executor or "process", args.workers, timeout_s)


def main(argv=None) -> int:
    p = _Parser(prog="python -m studies.spectrum", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="coarse meshes, 2 frequencies, one voltage step")
    p.add_argument("--out", default="results/spectrum", help="output folder (default results/spectrum)")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="wall-time limit per mpirun run")
    add_options(p)
    args = p.parse_args(argv)
    try:
        run_from_args(args, Path(args.out), args.quick, args.timeout)
    except ValueError as err:  # SceneError included: a bad option or --set names itself
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    return 0


if __name__ == "__main__":
    sys.exit(main())

