"""Scenes with the electric effect: the field around a fixed membrane, or the staggered electro-mechanical scheme.

Algorithm 1 (Sec. 4): for each voltage step, repeat {mesh the domain around the current membrane (gmsh, rank 0),
solve the phasor potential (dolfinx, all ranks), Maxwell-stress tractions at the shell's quadrature points,
consistent control-point loads (eq. 34), shell equilibrium under those loads from the last iterate (rank 0,
broadcast)} until ||gamma^{j+1} - gamma^j|| / ||gamma^j|| < tol. A step whose fixed point or Newton solve fails is
cut in half (adaptive substepping), at most `solver.max_cuts` times in a row.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from coupling.errors import RunFailed
from coupling.mechanics import (SurfaceWriter, energy_terms, load_state, mechanics_info, membrane_patch,
                                newton_options, save_state)
from coupling.outputs import RunOutput, plot_diameters
from coupling.scene import effects
from field_fem.output import write_potential
from field_fem.potential import ElectricalParameters, import_mesh, solve_potential
from field_fem.sphere import SingleShellSphere
from field_fem import units
from field_fem.traction import membrane_traction
from meshes.domain import build_octant_domain
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.loads import traction_loads
from shell_iga.quadrature import gauss_quadrature

PAPER_2V = {"axial_um": 12.05, "transverse_um": 5.56, "polar_um": 1.90, "force_z_half_pN": 140.8}
CSV_HEADER = "x_um,y_um,z_um,nx,ny,nz,jump_re_V,jump_im_V,fx_Pa,fy_Pa,fz_Pa"


def electrical_parameters(scene: dict, voltage: float) -> ElectricalParameters:
    e = scene["electric"]
    return ElectricalParameters(
        sigma_in=e["sigma_in_S_per_m"], eps_in=e["eps_in"], sigma_out=e["sigma_out_S_per_m"], eps_out=e["eps_out"],
        membrane_capacitance=e["membrane_C_F_per_m2"], membrane_conductance=e["membrane_G_S_per_m2"],
        electrode_capacitance=e["electrode_C_F_per_m2"], electrode_conductance=e["electrode_G_S_per_m2"],
        frequency=e["frequency_Hz"], voltage=voltage if e["applied"] == "electrodes" else 0.0)


def exact_sphere(scene: dict, field_v_per_m: float) -> SingleShellSphere:
    """The single-shell solution for the scene's media (uniform applied field along z)."""
    e, f = scene["electric"], scene["electric"]["frequency_Hz"]
    return SingleShellSphere(scene["geometry"]["radius_um"], units.field_strength(field_v_per_m),
                             units.complex_conductivity(e["sigma_in_S_per_m"], e["eps_in"], f),
                             units.complex_conductivity(e["sigma_out_S_per_m"], e["eps_out"], f),
                             units.admittance(e["membrane_G_S_per_m2"], e["membrane_C_F_per_m2"], f),
                             units.permittivity(e["eps_in"]), units.permittivity(e["eps_out"]))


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

    def write_csv(self, path: Path) -> None:
        table = np.column_stack([self.points, self.normals, self.jump.real, self.jump.imag, self.traction])
        np.savetxt(path, table, delimiter=",", header=CSV_HEADER, comments="", fmt="%.9g")


class FieldSolver:
    """Mesh + potential + tractions for a given membrane surface; every rank calls `solve` together."""

    def __init__(self, scene: dict, quad, comm=MPI.COMM_WORLD):
        self.scene, self.quad, self.comm = scene, quad, comm
        m = scene["field_mesh"]
        self.mesh_args = dict(box=tuple(m["box_um"]), membrane_size=m["membrane_size_um"], growth=m["growth"],
                              max_size=m["max_size_um"], order=m["geometry_order"])
        self.degree = int(m["element"][1])
        self.solver = m["solver"]

    def solve(self, surface, load: float) -> MembraneField:
        e = self.scene["electric"]
        t0 = time.perf_counter()
        mesh_data, error = None, None
        if self.comm.rank == 0:
            try:
                mesh_data = build_octant_domain(surface, **self.mesh_args)
            except ValueError as err:  # MeshQualityError included: the other ranks must not wait for a mesh
                error = str(err)
        error = self.comm.bcast(error)
        if error is not None:
            raise RunFailed(f"meshing the field domain at load {load:g} failed: {error}")
        t1 = time.perf_counter()
        field_mesh = import_mesh(mesh_data, self.comm)
        dirichlet = None
        if e["applied"] == "uniform":
            dirichlet = exact_sphere(self.scene, load).box_dirichlet()
        solution = solve_potential(field_mesh, electrical_parameters(self.scene, load), degree=self.degree,
                                   solver=self.solver, dirichlet=dirichlet)
        t2 = time.perf_counter()
        s = current_state(self.quad, surface.control_points.reshape(-1, 3))
        normals, a = normal_and_area(s)
        points = s[:, 0]
        sample = membrane_traction(solution, points, normals)
        t3 = time.perf_counter()
        stats = self.comm.bcast(None if mesh_data is None else mesh_data.stats)
        return MembraneField(points, normals, a * self.quad.weight, sample["jump"], sample["traction"], solution,
                             {"mesh_s": t1 - t0, "solve_s": t2 - t1, "traction_s": t3 - t2},
                             {"n_dof": int(solution.n_dofs), "n_cells": int(stats.n_cells),
                              "krylov_iterations": int(solution.iterations),
                              "min_quality": float(stats.min_quality)})


def _field_info(scene: dict, field: MembraneField, timings: dict) -> dict:
    m = scene["field_mesh"]
    return {"element": m["element"], "geometry_order": m["geometry_order"], "solver": m["solver"],
            "n_dof": field.stats["n_dof"], "n_cells": field.stats["n_cells"],
            "krylov_iterations": field.stats["krylov_iterations"], "min_quality": field.stats["min_quality"],
            "mesh_s": timings["mesh_s"], "solve_s": timings["solve_s"], "traction_s": timings["traction_s"],
            "ranks": MPI.COMM_WORLD.size}


def _loads(scene: dict) -> np.ndarray:
    e = scene["electric"]
    top = e["voltage_V"] if e["applied"] == "electrodes" else e["field_V_per_m"]
    return np.linspace(0.0, top, e["steps"] + 1)[1:]


def run_electric(scene: dict, out: Path, resume: bool = False, verbose: bool = True):
    if set(energy_terms(scene)):
        return run_coupled(scene, out, resume, verbose)
    return run_field(scene, out, resume, verbose)


def run_field(scene: dict, out: Path, resume: bool = False, verbose: bool = True):
    """The field around a fixed membrane at each load level (sphere_field, rbc_field)."""
    comm = MPI.COMM_WORLD
    surface, fit_error = membrane_patch(scene)
    quad = gauss_quadrature(surface)
    solver = FieldSolver(scene, quad, comm)
    output = RunOutput(out, scene) if comm.rank == 0 else None
    unit = "V" if scene["electric"]["applied"] == "electrodes" else "V/m"
    for step, load in enumerate(_loads(scene), start=1):
        field = solver.solve(surface, load)
        write_potential(field.solution, Path(out) / f"potential_{step:03d}.xdmf")
        if comm.rank != 0:
            continue
        field.write_csv(output.folder / f"membrane_{step:03d}.csv")
        record = {"step": step, "load": float(load), "force_z_half_pN": field.force_z_half(),
                  "force_z_octant_pN": field.force_z_half() / 4, "jump_max_V": float(np.abs(field.jump).max()),
                  **field.timings}
        if scene["electric"]["applied"] == "uniform":
            record.update(_sphere_errors(scene, load, field))
        output.set("field", _field_info(scene, field, field.timings))
        output.add_step(record)
        if verbose:
            extra = "".join(f"  {k} {record[k]:.3g}" for k in ("jump_rel_l2", "traction_rel_l2") if k in record)
            print(f"[field] step {step} load {load:g} {unit}  dofs {field.stats['n_dof']}  "
                  f"F_z(half) {record['force_z_half_pN']:.4g} pN{extra}  mesh {field.timings['mesh_s']:.2f} s  "
                  f"solve {field.timings['solve_s']:.2f} s  {output.elapsed():.1f} s", flush=True)
    if comm.rank == 0:
        output.set("mechanics", {"degree": scene["discretization"]["degree"],
                                 "ctrl_per_dir": scene["discretization"]["ctrl_per_dir"],
                                 "n_ctrl": int(surface.n_ctrl), "n_dof": 0, "fit_error_um": float(fit_error)})
    return output


def _sphere_errors(scene: dict, load: float, field: MembraneField) -> dict:
    """Relative L2 errors over the membrane against the exact single-shell solution."""
    exact = exact_sphere(scene, load)
    w = field.area
    jump_exact, f_exact = exact.jump(field.points), exact.traction(field.points)
    return {"jump_rel_l2": float(np.sqrt(w @ np.abs(field.jump - jump_exact) ** 2 / (w @ np.abs(jump_exact) ** 2))),
            "traction_rel_l2": float(np.sqrt(w @ np.sum((field.traction - f_exact) ** 2, axis=1)
                                             / (w @ np.sum(f_exact ** 2, axis=1))))}


def run_coupled(scene: dict, out: Path, resume: bool = False, verbose: bool = True):
    raise RunFailed("the coupled electro-mechanical scheme is not built yet")
