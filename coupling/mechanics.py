"""Scene -> shell model, and the mechanics-only experiment: optical tweezers (paper Sec. 5.1).

Imports shell_iga only: a scene without the electric effect never touches gmsh, dolfinx or MPI.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.materials import parameter_set
from coupling.outputs import RunOutput, mirrored_cell_surface, plot_diameters, write_pvd, write_surface_vtu
from coupling.scene import GRADE_TOWARD, MECHANICS, effects
from shell_iga.geometry import UNIFORM, rbc_octant, sphere_octant
from shell_iga.newton import LoadStepError, NewtonOptions, follow_load_path
from shell_iga.model import ShellModel, tweezers_model

PAPER_AXIAL_200PN = 15.894  # um, Sec. 5.1 converged k-refinement value


def knot_grading(discretization: dict) -> tuple:
    """(ratio, toward) of the u and v knot spans (shell_iga.nurbs.graded_breaks) the scene asks for."""
    ratio = discretization["grading_ratio"]
    ratio_u, ratio_v = ratio if isinstance(ratio, list) and len(ratio) == 2 else (np.ravel(ratio)[0],) * 2
    toward_u, toward_v = GRADE_TOWARD[discretization["grade_toward"]]
    return (float(ratio_u), toward_u), (UNIFORM if toward_v is None else (float(ratio_v), toward_v))


def membrane_patch(scene: dict):
    """The reference octant patch of the scene and its geometric fit error [um] (0 for the exact sphere)."""
    g, d = scene["geometry"], scene["discretization"]
    grading = knot_grading(d)
    if g["shape"] == "sphere":
        return sphere_octant(g["radius_um"], d["degree"], d["ctrl_per_dir"], grading), 0.0
    return rbc_octant(d["degree"], d["ctrl_per_dir"], R=g["radius_um"], grading=grading)


def energy_terms(scene: dict) -> tuple[str, ...]:
    return tuple(t for t in MECHANICS if t in effects(scene))


def newton_options(scene: dict) -> tuple[NewtonOptions, int]:
    s = scene["solver"]
    return NewtonOptions(residual_rtol=s["tolerance"], increment_rtol=s["tolerance"],
                         max_iterations=s["max_iterations"]), s["max_cuts"]


def mechanics_info(scene: dict, model: ShellModel, fit_error: float) -> dict:
    d = scene["discretization"]
    return {"degree": d["degree"], "ctrl_per_dir": d["ctrl_per_dir"], "grading_ratio": d["grading_ratio"],
            "grade_toward": d["grade_toward"], "knots_u": model.surface.knots[0].tolist(),
            "knots_v": model.surface.knots[1].tolist(), "n_ctrl": int(model.surface.n_ctrl),
            "n_dof": int(model.n_dof), "n_dof_unreduced": 3 * int(model.surface.n_ctrl),
            "terms": list(energy_terms(scene)), "fit_error_um": float(fit_error)}


class SurfaceWriter:
    """Whole-cell ParaView surfaces per step (mirrored octant on a fine parameter grid) and their .pvd series."""

    def __init__(self, output: RunOutput, reference, n_grid: int | None = None):
        n = n_grid or max(41, 3 * reference.shape[0])
        t = np.linspace(0.0, 1.0, n)
        self.u, self.v = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
        self.shape = (n, n, 3)
        self.ctrl, self.R = reference.basis(self.u, self.v, nders=0)[:2]
        self.X = self._points(reference.control_points)
        self.folder = output.folder / "surfaces"
        self.folder.mkdir(exist_ok=True)
        self.entries = [(s["load"], s["surface_file"]) for s in output.steps if "surface_file" in s]

    def _points(self, control_points):
        return np.einsum("na,nak->nk", self.R, control_points.reshape(-1, 3)[self.ctrl])

    def write(self, step: int, load: float, control_points, point_data: dict | None = None) -> str:
        x = self._points(control_points)
        data = {"displacement_um": (x - self.X).reshape(self.shape)}
        data.update({k: v.reshape(self.shape[:2] + (-1,)) for k, v in (point_data or {}).items()})
        pts, tri, pdata = mirrored_cell_surface(x.reshape(self.shape), data)
        name = f"surfaces/cell_{step:03d}.vtu"
        write_surface_vtu(self.folder.parent / name, pts, tri, pdata)
        self.entries.append((load, name))
        write_pvd(self.folder.parent / "cell.pvd", self.entries)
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
    path = folder / "state.npz"
    if not path.exists():
        return None
    with np.load(path) as data:
        return data[name] if name in data.files else None


def run_tweezers(scene: dict, out: Path, resume: bool = False, verbose: bool = True,
                 stop_after: int | None = None) -> RunOutput:
    """16 load steps of the bead force to F (Sec. 5.1); each converged step is written as it completes."""
    t_start = time.perf_counter()
    surface, fit_error = membrane_patch(scene)
    tw = scene["tweezers"]
    model = tweezers_model(surface, parameter_set(scene["material"]), energy_terms(scene),
                           contact_diameter_um=tw["contact_diameter_um"])
    output = RunOutput(out, scene, resume=resume)
    output.set("mechanics", mechanics_info(scene, model, fit_error))
    surfaces = SurfaceWriter(output, surface)
    first, load0, a0 = load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))
    del output.steps[first:]
    output.results.pop("stopped", None)
    if first == 0:
        surfaces.entries = []
        surfaces.write(0, 0.0, surface.control_points)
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
        d = model.diameters(a)
        now = time.perf_counter()
        record = {"step": step, "load": float(load), "axial_um": d.axial, "transverse_um": d.transverse,
                  "polar_um": d.polar, "newton_iterations": info.iterations, "wall_s": now - clock["t"],
                  "surface_file": surfaces.write(step, load, model.current_control_points(a))}
        clock["t"] = now
        output.add_step(record)
        save_state(output.folder, step, load, a)
        if verbose:
            print(f"[tweezers] step {step:2d}/{tw['steps']}  F = {load:7.2f} pN  axial {d.axial:7.3f}  "
                  f"transverse {d.transverse:6.3f}  polar {d.polar:6.3f} um  newton {info.iterations:2d}  "
                  f"{output.elapsed():6.2f} s", flush=True)

    try:
        follow_load_path(model, a0, loads, on_step=on_step, options=options, load0=load0, max_cuts=max_cuts)
    except LoadStepError as err:
        output.set("stopped", str(err))  # where and why, beside the converged steps
        raise RunFailed(f"tweezers stopped: {err}; {len(output.steps)} converged steps kept in {output.folder}") \
            from None
    finally:
        if output.steps:
            plot_diameters(output.folder / "diameters.png", output.steps, "bead force F [pN]",
                           reference={"paper, 200 pN": ([200.0], [PAPER_AXIAL_200PN])}
                           if scene["geometry"]["shape"] == "rbc" else None)
        output.flush()
    if verbose:
        print(f"[tweezers] done in {output.elapsed():.2f} s -> {output.folder}", flush=True)
    return output
