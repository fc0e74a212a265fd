"""The two electrical methods behind one field-solver interface: `solve(surface, load) -> MembraneField`.

`electric.method` chooses (coupling.fields.factory): "fem" is coupling.fields.fem.FieldSolver (gmsh mesh + dolfinx), "iga" is
coupling.fields.iga.IgaFieldSolver (field_iga: volumetric NURBS patches that share the membrane patch, spline
potential, direct solve on rank 0). Both have solve, sample, info, write_potential, restore_base, warm_state,
restore_warm, base, generation, counts and solve_split. The fixed point, the outputs and the studies receive a
MembraneField either way and never ask which they have.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coupling.membrane_csv import CSV_HEADER
from coupling.writer import WRITERS
from coupling.scene import typed
from field_fem import units
from field_fem.sphere import SingleShellSphere


# state.npz entries: the FEM field's last potential and right-hand side, every rank's owned part in rank order, and
# the parts' sizes (FieldSolver.warm_state): a resumed run's first field solve warm-starts as the uninterrupted one's
WARM_STATE = ("field_warm_w", "field_warm_b", "field_warm_sizes")


@dataclass
class MembraneField:
    """One field solve on one membrane configuration, sampled at the shell's quadrature points."""

    points: np.ndarray  # (n_q, 3) um
    normals: np.ndarray  # (n_q, 3) outward
    area: np.ndarray  # (n_q,) a * w: the current area of each sample, um^2
    jump: np.ndarray  # (n_q,) complex V
    traction: np.ndarray  # (n_q, 3) Pa
    solution: object
    timings: dict
    stats: dict

    def force_z_half(self) -> float:
        """z-resultant of f_gamma over the half cell z > 0 (four octants; the x, y mirror images add equally)."""
        return 4.0 * float(self.traction[:, 2] @ self.area)

    def write_csv(self, path: Path, files=None) -> None:
        """membrane_<step>.csv, here or by files (a coupling.writer.FileWriter)."""
        table = np.column_stack([self.points, self.normals, self.jump.real, self.jump.imag, self.traction])
        (WRITERS["csv"] if files is None else lambda *args: files.write("csv", *args))(path, table, CSV_HEADER)


def field_info(solver, field: MembraneField, ranks: int) -> dict:
    """results.json `field`: the size and seconds of the last solve, and what the method says of itself."""
    return {"n_dof": field.stats["n_dof"], "n_cells": field.stats["n_cells"], "mesh_s": field.timings["mesh_s"],
            "solve_s": field.timings["solve_s"], "traction_s": field.timings["traction_s"], "ranks": ranks,
            **solver.info(field)}


def cell_media(scene) -> tuple:
    """(sigma*_in, sigma*_out, Y_m, eps_in, eps_out) of the scene (a Scene or its resolved dict) in the solvers'
    units (field_fem.units), at its frequency: what the exact sphere and the IGA field take alike."""
    e = typed(scene).electric
    f = e.frequency_Hz
    return (units.complex_conductivity(e.sigma_in_S_per_m, e.eps_in, f),
            units.complex_conductivity(e.sigma_out_S_per_m, e.eps_out, f),
            units.admittance(e.membrane_G_S_per_m2, e.membrane_C_F_per_m2, f),
            units.permittivity(e.eps_in), units.permittivity(e.eps_out))


def exact_sphere(scene, field_v_per_m: float) -> SingleShellSphere:
    """The single-shell solution for the scene's media (uniform applied field along z)."""
    return SingleShellSphere(typed(scene).geometry.radius_um, units.field_strength(field_v_per_m),
                             *cell_media(scene))
