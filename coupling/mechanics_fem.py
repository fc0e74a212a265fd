"""The tweezers experiment (paper Sec. 5.1) on the rotation-free triangle shell (shell_fem), for the scene key
discretization.method = "fem": the same membrane law, load model, load steps, solver and outputs as
coupling.mechanics.run_tweezers on the IGA shell. Imports shell_fem and shell_iga only.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.materials import parameter_set, resolved_material
from coupling.mechanics import (OCTANTS, PAPER_AXIAL_200PN, energy_terms, load_state, measured_diameters,
                                newton_options, save_state, state_record)
from coupling.outputs import DiametersPlotter, RunOutput, write_pvd, write_surface_vtu
from shell_fem.mesh import whole_cell_mesh
from shell_fem.model import FemShellModel, tweezers_model
from shell_iga.newton import LoadStepError, follow_load_path


def fem_model(scene: dict) -> FemShellModel:
    g, tw = scene["geometry"], scene["tweezers"]
    return tweezers_model(scene["discretization"]["fem_elements_per_edge"], g["shape"], g["radius_um"],
                          parameter_set(scene["material"]), energy_terms(scene), tw["contact_diameter_um"])


def fem_mechanics_info(scene: dict, model: FemShellModel) -> dict:
    mesh = model.mesh
    return {"method": "fem", "element": "basic shell triangle (Onate and Zarate 2000): constant-strain membrane, "
            "curvature from the six-node patch", "fem_elements_per_edge": scene["discretization"]["fem_elements_per_edge"],
            "n_nodes": int(mesh.n_nodes), "n_triangles": int(len(mesh.triangles)), "n_dof": int(model.n_dof),
            "n_dof_unreduced": 3 * int(mesh.n_nodes), "terms": list(energy_terms(scene)),
            "material": resolved_material(model.shell.params, OCTANTS * model.shell.reference_volume)}


class FemSurfaceWriter:
    """Whole-cell ParaView surfaces per step: the octant's triangulation mirrored into the eight octants (nodes on the
    planes merged), with the displacement and the relative area change of the triangles, averaged to the nodes."""

    def __init__(self, output: RunOutput, model: FemShellModel, enabled: bool):
        self.enabled = enabled
        self.root = output.folder
        self.entries = [(r["load"], r["surface_file"]) for r in output.rows() if r.get("surface_file")]
        if not enabled:
            return
        octant = model.mesh
        self.whole = whole_cell_mesh(octant)
        index = {tuple(label): i for i, label in enumerate(octant.lattice)}
        self.source = np.array([index[tuple(np.abs(label))] for label in self.whole.lattice])
        self.sign = np.where(self.whole.lattice < 0, -1.0, 1.0)
        self.X = octant.X
        self.triangles = octant.triangles
        self.reference_area = self._areas(self.X)
        (self.root / "surfaces").mkdir(exist_ok=True)

    def _areas(self, x):
        P = x[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)

    def write(self, step: int, load: float, x: np.ndarray) -> str | None:
        if not self.enabled:
            return None
        change = self._areas(x) / self.reference_area - 1.0
        tri = self.triangles
        node_change = np.bincount(tri.ravel(), weights=np.repeat(change, 3), minlength=len(x)) \
            / np.bincount(tri.ravel(), minlength=len(x))
        points = x[self.source] * self.sign
        data = {"displacement_um": (x - self.X)[self.source] * self.sign, "area_change": node_change[self.source]}
        name = f"surfaces/cell_{step:03d}.vtu"
        write_surface_vtu(self.root / name, points, self.whole.triangles, data)
        self.entries.append((load, name))
        write_pvd(self.root / "cell.pvd", self.entries)
        return name


def run_tweezers_fem(scene: dict, out: Path, resume: bool = False, verbose: bool = True,
                     stop_after: int | None = None, resumed_with: dict | None = None) -> RunOutput:
    """coupling.mechanics.run_tweezers on the triangle shell: 16 load steps of the bead force to F, each written."""
    t_start = time.perf_counter()
    tw = scene["tweezers"]
    model = fem_model(scene)
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with)
    output.results["mechanics"] = fem_mechanics_info(scene, model)
    surfaces = FemSurfaceWriter(output, model, scene["output"]["surface_samples_per_element"] > 0)
    if "rest" not in output.results:
        output.results["rest"] = {**state_record(model, 0, 0.0, np.zeros(model.n_dof)), "newton_iterations": 0,
                                  "surface_file": surfaces.write(0, 0.0, model.mesh.X)}
    output.flush()
    first, load0, a0 = load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))
    loads = np.linspace(0.0, tw["force_pN"], tw["steps"] + 1)[first + 1:(stop_after or tw["steps"]) + 1]
    options, max_cuts = newton_options(scene)
    clock = {"t": time.perf_counter(), "step": first}
    if verbose:
        print(f"[tweezers] fem n={scene['discretization']['fem_elements_per_edge']} nodes={model.mesh.n_nodes} "
              f"dofs={model.n_dof} terms={','.join(energy_terms(scene))} set={scene['material']['parameter_set']} "
              f"setup {time.perf_counter() - t_start:.2f} s", flush=True)

    def on_step(load, a, info):
        clock["step"] += 1
        step = clock["step"]
        record = {**state_record(model, step, load, a), "newton_iterations": info.iterations,
                  "surface_file": surfaces.write(step, load, model.current_nodes(a))}
        now = time.perf_counter()
        record["wall_s"] = now - clock["t"]
        clock["t"] = now
        output.add_step(record)
        save_state(output.folder, step, load, a)
        if verbose:
            print(f"[tweezers] step {step:2d}/{tw['steps']}  F = {load:7.2f} pN  axial {record['axial_um']:7.3f}  "
                  f"transverse {record['transverse_um']:6.3f}  polar {record['polar_um']:6.3f} um  "
                  f"newton {info.iterations:2d}  {output.elapsed():6.2f} s", flush=True)

    plotter = DiametersPlotter()
    try:
        follow_load_path(model, a0, loads, on_step=on_step, options=options, load0=load0, max_cuts=max_cuts)
    except LoadStepError as err:
        output.set("stopped", str(err))
        raise RunFailed(f"tweezers stopped: {err}; {len(output.steps)} converged steps kept in {output.folder}") \
            from None
    finally:
        plotter.plot(output.folder / "diameters.png", output.rows(), "bead force F [pN]",
                     reference={"paper, 200 pN": ([200.0], [PAPER_AXIAL_200PN])}
                     if scene["geometry"]["shape"] == "rbc" else None, measured=measured_diameters(scene))
        output.flush()
    output.finish(tw["steps"], "tweezers", verbose)
    return output
