"""The IGA field method behind coupling.fields.interface: volumetric NURBS patches that share the membrane
patch (field_iga), the spline potential with the admittance jump, a direct solve (MUMPS) on rank 0, and the tractions
at the shell's (u, v) directly (no point location). The membrane patch is the IGA shell's surface, or a NURBS fit of
the triangle shell's nodes (coupling.fields.fitted).
"""
from __future__ import annotations

import time

import numpy as np

from coupling.errors import RunFailed
from coupling.fields.fitted import FittedMembrane, PatchMembrane
from coupling.fields.interface import MembraneField, cell_media, exact_sphere
from coupling.ranks import wait_for_root
from coupling.scene import SceneError, typed
from field_fem import units
from field_iga.output import write_potential
from field_iga.patches import DegenerateParametrisation, fluid_frame, octant_patches
from field_iga.potential import Media, solve_potential
from field_iga.space import Resolution, discretise
from field_iga.traction import membrane_traction


def resolution(scene) -> Resolution:
    """[field_iga] of the scene (a Scene or its resolved dict) as field_iga's Resolution."""
    r = typed(scene).field_iga
    return Resolution(r.degree, r.elements_uv, r.elements_interior, r.elements_near, r.elements_far,
                      float(r.far_ratio), float(r.near_ratio), r.elements_offset)


def media(scene, load: float) -> Media:
    """Scene data (SI) -> the solver's units; load is the voltage (electrodes) or the applied field (uniform)."""
    e = typed(scene).electric
    return Media(*cell_media(scene), units.admittance(e.electrode_G_S_per_m2, e.electrode_C_F_per_m2, e.frequency_Hz),
                 float(load) if e.applied == "electrodes" else 0.0)


class IgaFieldSolver:
    """Patches on the current membrane + spline potential + tractions at the shell's (u, v), on rank 0, broadcast.

    The fluid patch's kink lines, intermediate surface and box layer are made once from the reference membrane
    (field_iga.patches.fluid_frame); each surface only replaces the membrane layer, and a map with det J <= 0 at a
    quadrature point stops the run with the reason (as a degenerate mesh does for FEM).
    """

    def __init__(self, scene, quad, comm):
        scene = typed(scene)
        self.scene, self.quad, self.comm = scene, quad, comm
        self.resolution = resolution(scene)
        # the membrane patch: the IGA shell's surface, or the NURBS fit of the triangle shell's nodes
        self.membrane = (FittedMembrane if scene.discretization.method == "fem" else PatchMembrane)(scene, quad)
        reference = self.membrane.reference
        r, box = scene.field_iga, tuple(scene.field_mesh.box_um)
        try:
            self.frame = fluid_frame(reference, box, r.intermediate_radius_um, r.offset_um)
        except DegenerateParametrisation as err:  # bad input, not a failed run: name the key that sets it
            key, value = (("field_iga.intermediate_radius_um", r.intermediate_radius_um)
                          if r.intermediate_radius_um is not None else ("field_mesh.box_um", list(box)))
            raise SceneError(f"{key} = {value!r}: {err}") from None
        self.base = None  # the FEM solver's moving-mesh state; nothing to keep here
        self.counts = {}
        self.generation = 0  # the map from membrane to loads never changes discontinuously: no mesh to replace
        self.solve_split = ("assembly_s", "linear_solve_s")  # the parts of solve_s, summed over a coupled run

    def restore_base(self, surface, control_points):
        """Nothing to rebuild: the patches are made from each surface directly."""

    def warm_state(self) -> dict:
        """No iterative solve to start: the direct solve needs no last potential in state.npz."""
        return {}

    def restore_warm(self, saved: dict):
        """Nothing to restore (warm_state)."""

    def solve(self, surface, load: float, step_start: bool = True, same_mesh: bool = False, ahead=None):
        """The field on surface at load (step_start, same_mesh and ahead concern the FEM mesh; the patches are made
        from each surface)."""
        payload, solution, error = None, None, None
        if self.comm.rank == 0:
            try:
                payload, solution = self._solve(surface, load)
            except DegenerateParametrisation as err:
                error = str(err)
        wait_for_root(self.comm)
        error = self.comm.bcast(error)
        if error is not None:
            raise RunFailed(f"the IGA field patches at load {load:g} are degenerate: {error}")
        # only rank 0 keeps the solution (for the ParaView file); the samples go to every rank
        points, normals, area, jump, traction, timings, stats = self.comm.bcast(payload)
        return MembraneField(points, normals, area, jump, traction, solution, timings, stats)

    def _solve(self, surface, load):
        t0 = time.perf_counter()
        patch = self.membrane.patch(surface)
        d = discretise(octant_patches(patch, self.frame), self.resolution)
        t1 = time.perf_counter()
        dirichlet = None
        if self.scene.electric.applied == "uniform":
            phi_out = exact_sphere(self.scene, load).phi_out
            dirichlet = {face: phi_out for face in ("top", "outer_x", "outer_y")}
        solution = solve_potential(d, media(self.scene, load), dirichlet)
        t2 = time.perf_counter()
        sample = membrane_traction(solution, self.membrane.uv)
        points, normals, area = self.membrane.samples(surface, sample["points"])
        t3 = time.perf_counter()
        elements = int(sum(np.prod([len(sp.breaks) - 1 for sp in ps.spaces]) for ps in (d.interior, d.fluid)))
        stats = {"method": "iga", "n_dof": int(d.n_dof), "n_cells": elements,
                 "krylov_iterations": solution.stats["krylov_iterations"],
                 "membrane_fit_um": self.membrane.fit_residual(surface, patch),
                 "min_det_J_ratio": float(min(solution.stats["det_J_ratio_interior"],
                                          solution.stats["det_J_ratio_fluid"])),
                 **{k: solution.stats[k] for k in ("det_J_min_interior", "det_J_min_fluid",
                                                   "scaled_jacobian_min_interior", "scaled_jacobian_min_fluid")}}
        timings = {"mesh_s": t1 - t0, "solve_s": t2 - t1, "traction_s": t3 - t2,
                   "assembly_s": solution.timings["assembly_s"], "linear_solve_s": solution.timings["solve_s"]}
        return (points, normals, area, sample["jump"], sample["traction"], timings, stats), solution

    def write_potential(self, solution, path, files=None):
        """potential_<step>.vtu sampled on the patches, by rank 0, which alone holds the solution (meshio's writer,
        here: files, the coupled run's coupling.writer.FileWriter, is not used)."""
        return None if solution is None else write_potential(solution, path)

    def info(self, field: MembraneField) -> dict:
        """results.json `field`: the patch resolution in place of the FEM mesh keys, det J, the solve's split."""
        r = self.scene.field_iga
        # the patches take the membrane patch's (u, v) degrees and are linear across their layers (field_iga.patches);
        # field_iga.degree is the potential's, and det J's ratio is no mesh quality
        p = self.membrane.reference.degree[0]
        return {"method": "iga", "element": f"NURBS p={r.degree}", "geometry_order": [p, p, 1],
                **self.membrane.describe(field.stats),
                "solver": "mumps", "krylov_iterations": field.stats["krylov_iterations"],
                "min_det_J_ratio": field.stats["min_det_J_ratio"],
                "resolution": dict(self.scene.resolved["field_iga"]), **{k: v for k, v in field.stats.items() if k.startswith(("det_J", "scaled"))},
                **{k: field.timings[k] for k in ("assembly_s", "linear_solve_s")}}

    def sample(self, solution, surface, uv, pole_gap=1e-9) -> dict:
        """The jump and the traction at the parameters uv (n, 2) of rank 0, evaluated there directly, on every
        rank; the collapsed pole, which has no normal, is taken a hair off the pole."""
        sample = None
        if self.comm.rank == 0:
            found = membrane_traction(solution, np.stack([np.maximum(uv[:, 0], pole_gap), uv[:, 1]], axis=1))
            sample = {"jump": found["jump"], "traction": found["traction"]}
        wait_for_root(self.comm)
        return self.comm.bcast(sample)
