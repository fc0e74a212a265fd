"""Scene -> shell model, and the mechanics-only experiment: optical tweezers (paper Sec. 5.1).

Imports shell_iga only: a scene without the electric effect never touches gmsh, dolfinx or MPI.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.materials import parameter_set, resolved_material
from coupling.measured import read_measured_csv
from coupling.outputs import DiametersPlotter, RunOutput, mirrored_cell_surface, write_pvd, write_surface_vtu
from coupling.scene import GRADE_TOWARD, MECHANICS, SceneError, effects
from shell_iga.geometry import UNIFORM, rbc_octant, sphere_octant
from shell_iga.energies import membrane_tension
from shell_iga.kinematics import current_metric, current_state, normal_and_area, reference_geometry
from shell_iga.newton import LoadStepError, NewtonOptions, follow_load_path
from shell_iga.model import ShellModel, tweezers_model
from shell_iga.quadrature import SurfaceQuadrature

PAPER_AXIAL_200PN = 15.894  # um, Sec. 5.1 converged k-refinement value
OCTANTS = 8  # the modelled octant is one eighth of the cell


def knot_grading(discretization: dict) -> tuple:
    """(ratio, toward) of the u and v knot spans (shell_iga.nurbs.graded_breaks) the scene asks for."""
    ratio = discretization["grading_ratio"]
    ratio_u, ratio_v = ratio if isinstance(ratio, list) and len(ratio) == 2 else (np.ravel(ratio)[0],) * 2
    toward_u, toward_v = GRADE_TOWARD[discretization["grade_toward"]]
    return (float(ratio_u), toward_u), (UNIFORM if toward_v is None else (float(ratio_v), toward_v))


FIT_TOLERANCE = 0.01
"""Largest meridian fit error, relative to the cell's radius, of an Evans-Fung patch a scene may use: a strongly
graded coarse net leaves the pole's region to one long knot span, and the fitted cell is another cell (measured:
p = 2, 8 x 8, ratio [32, 64] misses the meridian by 0.31 um and the reference area by +5 %)."""


def membrane_patch(scene: dict):
    """The reference octant patch of the scene and its geometric fit error [um] (0 for the exact sphere)."""
    g, d = scene["geometry"], scene["discretization"]
    grading = knot_grading(d)
    if g["shape"] == "sphere":
        return sphere_octant(g["radius_um"], d["degree"], d["ctrl_per_dir"], grading), 0.0
    patch, error = rbc_octant(d["degree"], d["ctrl_per_dir"], R=g["radius_um"], grading=grading)
    if error > FIT_TOLERANCE * g["radius_um"]:
        raise SceneError(f"discretization.grading_ratio = {d['grading_ratio']!r}: with degree {d['degree']} and "
                         f"{d['ctrl_per_dir']} control points per direction the Evans-Fung meridian is fitted to "
                         f"{error:.3g} um (> {FIT_TOLERANCE * g['radius_um']:.3g} um); grade less or add control points")
    return patch, error


def energy_terms(scene: dict) -> tuple[str, ...]:
    return tuple(t for t in MECHANICS if t in effects(scene))


def newton_options(scene: dict) -> tuple[NewtonOptions, int]:
    s = scene["solver"]
    return NewtonOptions(residual_rtol=s["tolerance"], increment_rtol=s["tolerance"],
                         max_iterations=s["max_iterations"]), s["max_cuts"]


def mechanics_info(scene: dict, model: ShellModel, fit_error: float) -> dict:
    d = scene["discretization"]
    params = model.shell.params
    return {"degree": d["degree"], "ctrl_per_dir": d["ctrl_per_dir"], "grading_ratio": d["grading_ratio"],
            "grade_toward": d["grade_toward"], "knots_u": model.surface.knots[0].tolist(),
            "knots_v": model.surface.knots[1].tolist(), "n_ctrl": int(model.surface.n_ctrl),
            "n_dof": int(model.n_dof), "n_dof_unreduced": 3 * int(model.surface.n_ctrl),
            "terms": list(energy_terms(scene)), "fit_error_um": float(fit_error),
            "material": resolved_material(params, OCTANTS * model.shell.reference_volume)}


def cell_measures(model: ShellModel, a: np.ndarray) -> dict:
    """Whole-cell area and enclosed volume (eq. 8) and their changes relative to the reference cell: what the local
    area and volume penalties hold (the README's polar-gap argument rests on them)."""
    def area(x):
        return OCTANTS * float(model.quad.weight @ normal_and_area(current_state(model.quad, x))[1])

    x = model.current_control_points(a)
    area, area0 = area(x), area(model.X)
    volume, volume0 = OCTANTS * model.shell.volume(x.ravel()), OCTANTS * model.shell.reference_volume
    return {"area_um2": area, "area_change": area / area0 - 1.0, "volume_um3": volume,
            "volume_change": volume / volume0 - 1.0}


def state_record(model: ShellModel, step: int, load: float, a: np.ndarray) -> dict:
    """The per-step values every mechanics-bearing run reports: load, diameters, area and volume."""
    d = model.diameters(a)
    return {"step": step, "load": float(load), "axial_um": d.axial, "transverse_um": d.transverse,
            "polar_um": d.polar, **cell_measures(model, a)}


class SurfaceWriter:
    """Whole-cell ParaView surfaces per step (the mirrored octant on a parameter grid) and their .pvd series.

    The grid has output.surface_samples_per_element points per knot span and direction plus one (43 x 43 per
    octant for p = 3 on 24 x 24), so the files grow with the shell's resolution; 0 writes no surfaces. Each point
    carries the displacement, the principal stretches lambda_1 >= lambda_2 of the membrane (square roots of the
    eigenvalues of C = A^-1 a, A and a the reference and current metrics), the relative area change
    lambda_1 lambda_2 - 1 and, given the shell's material, the mean membrane tension of its in-plane terms
    (shell_iga.energies.membrane_tension).
    """

    def __init__(self, output: RunOutput, reference, samples_per_element: int, model: ShellModel | None = None):
        self.enabled = samples_per_element > 0
        self.root = output.folder
        self.entries = [(r["load"], r["surface_file"]) for r in output.rows() if r.get("surface_file")]
        if not self.enabled:
            return
        t_u, t_v = (np.linspace(0.0, 1.0, samples_per_element * (len(np.unique(k)) - 1) + 1) for k in reference.knots)
        self.u, self.v = (g.ravel() for g in np.meshgrid(t_u, t_v, indexing="ij"))
        self.shape = (t_u.size, t_v.size, 3)
        # the grid as a "quadrature" for the shell's kinematics; the metric is singular on the collapsed pole row
        # u = 0, so the kinematics take their limit there from u = 1e-6
        u = np.maximum(self.u, 1e-6)
        self.grid = SurfaceQuadrature(*reference.basis(u, self.v, nders=2), weight=np.ones_like(u),
                                      uv=np.column_stack([u, self.v]), element=np.zeros(u.size, dtype=int))
        self.reference = reference_geometry(self.grid, reference.control_points.reshape(-1, 3))
        self.X = reference.evaluate(self.u, self.v)
        self.material = None if model is None else (model.shell.params, model.shell.terms)
        (self.root / "surfaces").mkdir(exist_ok=True)

    def _membrane_fields(self, control_points) -> dict:
        s = current_state(self.grid, control_points.reshape(-1, 3))
        lam2 = np.linalg.eigvals(np.linalg.solve(self.reference.metric, current_metric(s))).real  # C: A-self-adjoint
        lam = np.sqrt(np.sort(lam2, axis=1)[:, ::-1])
        fields = {"stretch_1": lam[:, 0], "stretch_2": lam[:, 1], "area_change": lam[:, 0] * lam[:, 1] - 1.0}
        if self.material is not None:
            fields["tension_pN_per_um"] = membrane_tension(s, self.reference, *self.material)
        return fields

    def write(self, step: int, load: float, surface, point_data: dict | None = None,
              odd_in_z: tuple[str, ...] = ()) -> str | None:
        """Write the cell at this step; returns the file name (relative to the run folder) or None when off."""
        if not self.enabled:
            return None
        x = surface.evaluate(self.u, self.v)
        data = {"displacement_um": x - self.X, **self._membrane_fields(surface.control_points), **(point_data or {})}
        data = {k: v.reshape(self.shape[:2] + (-1,)) for k, v in data.items()}
        pts, tri, pdata = mirrored_cell_surface(x.reshape(self.shape), data, odd_in_z)
        name = f"surfaces/cell_{step:03d}.vtu"
        write_surface_vtu(self.root / name, pts, tri, pdata)
        self.entries.append((load, name))
        write_pvd(self.root / "cell.pvd", self.entries)
        return name


def save_state(folder: Path, step: int, load: float, a: np.ndarray, **arrays) -> None:
    """The last converged state (and any arrays a resumed run needs besides it), replaced atomically."""
    tmp = folder / "state.tmp.npz"
    np.savez(tmp, step=step, load=load, a=a, **arrays)
    tmp.replace(folder / "state.npz")


def load_state(folder: Path, n_dof: int):
    path = folder / "state.npz"
    if not path.exists():
        return 0, 0.0, np.zeros(n_dof)
    data = np.load(path)
    if data["a"].shape != (n_dof,):
        raise RunFailed(f"--resume: state.npz has {data['a'].shape[0]} unknowns, the scene {n_dof}")
    return int(data["step"]), float(data["load"]), data["a"]


def saved_array(folder: Path, name: str) -> np.ndarray | None:
    """An array that save_state stored beside the state, or None."""
    return saved_arrays(folder, (name,)).get(name)


def saved_arrays(folder: Path, names) -> dict:
    """Those of the named arrays that save_state stored beside the state."""
    path = folder / "state.npz"
    if not path.exists():
        return {}
    with np.load(path) as data:
        return {name: data[name] for name in names if name in data.files}


def measured_diameters(scene: dict) -> dict | None:
    """The scene's measured diameters for diameters.png (output.measured_csv), or None."""
    path = scene["output"]["measured_csv"]
    return read_measured_csv(path) if path else None


def write_rest(output: RunOutput, surfaces: SurfaceWriter, model: ShellModel, **zeros) -> None:
    """The unloaded cell as step 0 (load 0), once per run: history.csv, the plots and cell.pvd start there."""
    if "rest" not in output.results:
        output.results["rest"] = {**state_record(model, 0, 0.0, np.zeros(model.n_dof)), **zeros,
                                  "surface_file": surfaces.write(0, 0.0, model.surface)}


def run_tweezers(scene: dict, out: Path, resume: bool = False, verbose: bool = True,
                 stop_after: int | None = None, resumed_with: dict | None = None) -> RunOutput:
    """16 load steps of the bead force to F (Sec. 5.1); each converged step is written as it completes."""
    t_start = time.perf_counter()
    surface, fit_error = membrane_patch(scene)
    tw = scene["tweezers"]
    model = tweezers_model(surface, parameter_set(scene["material"]), energy_terms(scene),
                           contact_diameter_um=tw["contact_diameter_um"])
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with)
    output.results["mechanics"] = mechanics_info(scene, model, fit_error)
    surfaces = SurfaceWriter(output, surface, scene["output"]["surface_samples_per_element"], model)
    write_rest(output, surfaces, model, newton_iterations=0)
    output.flush()
    first, load0, a0 = load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))
    loads = np.linspace(0.0, tw["force_pN"], tw["steps"] + 1)[first + 1:(stop_after or tw["steps"]) + 1]
    options, max_cuts = newton_options(scene)
    clock = {"t": time.perf_counter(), "step": first}
    if verbose:
        print(f"[tweezers] p={scene['discretization']['degree']} n={surface.shape[0]}x{surface.shape[1]} "
              f"dofs={model.n_dof} terms={','.join(energy_terms(scene))} set={scene['material']['parameter_set']} "
              f"setup {time.perf_counter() - t_start:.2f} s", flush=True)

    def on_step(load, a, info):
        clock["step"] += 1
        step = clock["step"]
        record = {**state_record(model, step, load, a), "newton_iterations": info.iterations,
                  "surface_file": surfaces.write(step, load, model.current_surface(a))}
        now = time.perf_counter()
        record["wall_s"] = now - clock["t"]
        clock["t"] = now
        output.add_step(record)
        save_state(output.folder, step, load, a)
        if verbose:
            print(f"[tweezers] step {step:2d}/{tw['steps']}  F = {load:7.2f} pN  axial {record['axial_um']:7.3f}  "
                  f"transverse {record['transverse_um']:6.3f}  polar {record['polar_um']:6.3f} um  "
                  f"newton {info.iterations:2d}  {output.elapsed():6.2f} s", flush=True)

    def on_cut(trial, cuts, info):
        if verbose:
            print(f"[tweezers]   F = {trial:.4g} pN not reached ({info.reason}); cut {cuts} of at most {max_cuts}: "
                  f"half the increment", flush=True)

    plotter = DiametersPlotter()  # matplotlib loads beside the solve; started where nothing can fail before plot()
    try:
        follow_load_path(model, a0, loads, on_step=on_step, options=options, load0=load0, max_cuts=max_cuts,
                         on_cut=on_cut)
    except LoadStepError as err:
        output.set("stopped", f"{err} (loads in pN)")  # where and why, beside the converged steps
        # what to try: shorter increments from the start (a new run: tweezers.steps changes the problem's steps), or
        # more halvings of this one (solver.max_cuts may change on --resume)
        raise RunFailed(f"tweezers stopped: {err} (loads in pN); {len(output.steps)} converged steps kept in "
                        f"{output.folder}; try more load steps in a new run (--set tweezers.steps="
                        f"{2 * tw['steps']}) or more cuts (--resume {output.folder} --set solver.max_cuts="
                        f"{max_cuts + 4})") from None
    finally:
        plotter.plot(output.folder / "diameters.png", output.rows(), "bead force F [pN]",
                     reference={"paper, 200 pN": ([200.0], [PAPER_AXIAL_200PN])}
                     if scene["geometry"]["shape"] == "rbc" else None, measured=measured_diameters(scene))
        output.flush()
    output.finish(tw["steps"], "tweezers", verbose)
    return output
