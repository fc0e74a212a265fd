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
from coupling.field_methods import iga_grid_traction, make_field_solver, write_potential
from coupling.materials import parameter_set
from coupling.mechanics import (SurfaceWriter, energy_terms, load_state, mechanics_info, membrane_patch,
                                newton_options, save_state, saved_array)
from coupling.outputs import RunOutput, plot_diameters
from coupling.scene import effects
from field_fem.potential import ElectricalParameters, import_mesh, solve_potential
from field_fem.sphere import SingleShellSphere
from field_fem import units
from field_fem.traction import membrane_traction
from meshes.domain import build_octant_domain
from meshes.moving import MeshMover, membrane_nodes
from meshes.quality import MeshQualityError
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.loads import traction_loads
from shell_iga.model import ShellModel
from shell_iga.newton import solve_with_homotopy
from shell_iga.nurbs import closest_parameters
from shell_iga.quadrature import gauss_quadrature

PAPER_2V = {"axial_um": 12.05, "transverse_um": 5.56, "polar_um": 1.90, "force_z_half_pN": 140.8}
MESH_RETRY_FACTORS = (1.0, 0.8, 0.64)
MESH_INPUT_DECIMALS = 7
FIELD_MESH_BASE = "field_mesh_base"  # state.npz entry: the control net the moving field mesh was made on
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
    """Mesh + potential + tractions for a given membrane surface; every rank calls `solve` together.

    field_mesh.motion = "remesh" meshes the domain with gmsh for every surface. "move" keeps the last gmsh mesh and
    moves it onto the new surface (meshes.moving): its membrane nodes keep their NURBS parameters, as material
    points of the membrane, and the domain follows by harmonic extension; gmsh is called again only when the worst
    cell's mean ratio or Jacobian ratio falls below field_mesh.remesh_quality times its value in the gmsh mesh,
    or a membrane edge stretches or shrinks by more than a factor remesh_stretch.
    """

    def __init__(self, scene: dict, quad, comm=MPI.COMM_WORLD):
        self.scene, self.quad, self.comm = scene, quad, comm
        m = scene["field_mesh"]
        self.mesh_args = dict(box=tuple(m["box_um"]), membrane_size=m["membrane_size_um"], growth=m["growth"],
                              max_size=m["max_size_um"], order=m["geometry_order"])
        self.degree = int(m["element"][1])
        self.solver = m["solver"]
        self.motion, self.remesh_quality, self.remesh_stretch = m["motion"], m["remesh_quality"], m["remesh_stretch"]
        self.mover, self.uv = None, None  # MeshMover of the last gmsh mesh, parameters of its membrane nodes
        self.base = None  # the (rounded) control net that mesh was made on: with it a resumed run rebuilds it
        self.counts = {"gmsh_meshes": 0, "moved_meshes": 0}  # on the rank that meshes

    def restore_base(self, surface, control_points):
        """Rebuild the mesh to move from the control net it was made on, so that a resumed run continues as the
        uninterrupted one would have."""
        if self.motion == "move" and control_points is not None:
            self._set_base(surface.with_control_points(control_points))

    def _mesh(self, surface):
        """A mesh conforming to surface and None, or None and why none could be made."""
        # Mesh generation is discontinuous in its input: round-off differences between rank counts (the Krylov
        # solve sums in another order) would otherwise give a different mesh, and so ~1e-4 different tractions.
        # Rounding the net to 1e-7 um hands gmsh the same surface from 1 or 2 ranks (almost always).
        surface = surface.with_control_points(np.round(surface.control_points, MESH_INPUT_DECIMALS))
        if self.motion == "remesh":
            mesh, error = self._gmsh(surface)
            self.counts["gmsh_meshes"] += mesh is not None
            return mesh, error
        if self.mover is not None:
            try:
                fresh, q = self.mover.mesh.stats, self.remesh_quality
                mesh = self.mover.move(surface.evaluate(self.uv[:, 0], self.uv[:, 1]), q * fresh.min_quality,
                                       q * fresh.min_jacobian_ratio, self.remesh_stretch)
                self.counts["moved_meshes"] += 1
                return mesh, None
            except MeshQualityError:
                pass  # too distorted or stretched: mesh again
        error = self._set_base(surface)
        return (None, error) if error is not None else (self.mover.mesh, None)

    def _set_base(self, surface):
        """gmsh on surface, kept as the mesh to move; the error message if meshing failed, else None."""
        mesh, error = self._gmsh(surface)
        if mesh is None:
            return error
        self.counts["gmsh_meshes"] += 1
        nodes = membrane_nodes(mesh)
        self.mover, self.uv = MeshMover(mesh, nodes), closest_parameters(surface, mesh.points[nodes])
        self.base = np.array(surface.control_points)
        return None

    def _gmsh(self, surface):
        """gmsh on this rank; when curving a size-h mesh onto a tightly bent membrane fails (gmsh's high-order
        untangling can give up), retry finer, which resolves the curvature: h, 0.8 h, 0.64 h."""
        error = None
        for factor in MESH_RETRY_FACTORS:
            args = dict(self.mesh_args, membrane_size=self.mesh_args["membrane_size"] * factor)
            try:
                return build_octant_domain(surface, **args), None
            except ValueError as err:  # MeshQualityError included: the other ranks must not wait for a mesh
                error = str(err)
        return None, error

    def solve(self, surface, load: float) -> MembraneField:
        e = self.scene["electric"]
        t0 = time.perf_counter()
        mesh_data, error = None, None
        if self.comm.rank == 0:
            mesh_data, error = self._mesh(surface)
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


def _field_info(scene: dict, field: MembraneField) -> dict:
    m, timings = scene["field_mesh"], field.timings
    return {"element": m["element"], "geometry_order": m["geometry_order"], "solver": m["solver"],
            "n_dof": field.stats["n_dof"], "n_cells": field.stats["n_cells"],
            "krylov_iterations": field.stats["krylov_iterations"], "min_quality": field.stats["min_quality"],
            "mesh_s": timings["mesh_s"], "solve_s": timings["solve_s"], "traction_s": timings["traction_s"],
            "ranks": MPI.COMM_WORLD.size, **_method_info(scene, field)}


def _method_info(scene: dict, field: MembraneField) -> dict:
    """electric.method and, for IGA, the patch resolution in place of the FEM mesh keys."""
    if field.stats.get("method") != "iga":
        return {"method": "fem"}
    r = scene["field_iga"]
    return {"method": "iga", "element": f"NURBS p={r['degree']}", "geometry_order": r["degree"], "solver": "splu",
            "resolution": dict(r), **{k: v for k, v in field.stats.items() if k.startswith(("det_J", "scaled"))},
            **{k: field.timings[k] for k in ("assembly_s", "linear_solve_s")}}


def _loads(scene: dict) -> np.ndarray:
    e = scene["electric"]
    top = e["voltage_V"] if e["applied"] == "electrodes" else e["field_V_per_m"]
    return np.linspace(0.0, top, e["steps"] + 1)[1:]


def run_electric(scene: dict, out: Path, resume: bool = False, verbose: bool = True, stop_after: int | None = None):
    if set(energy_terms(scene)):
        return run_coupled(scene, out, resume, verbose, stop_after)
    return run_field(scene, out, verbose)


def run_field(scene: dict, out: Path, verbose: bool = True):
    """The field around a fixed membrane at each load level (sphere_field, rbc_field)."""
    comm = MPI.COMM_WORLD
    surface, fit_error = membrane_patch(scene)
    quad = gauss_quadrature(surface)
    solver = make_field_solver(scene, quad, comm)
    output = RunOutput(out, scene) if comm.rank == 0 else None
    unit = "V" if scene["electric"]["applied"] == "electrodes" else "V/m"
    for step, load in enumerate(_loads(scene), start=1):
        field = solver.solve(surface, load)
        write_potential(field.solution, Path(out) / f"potential_{step:03d}.vtu")
        if comm.rank != 0:
            continue
        field.write_csv(output.folder / f"membrane_{step:03d}.csv")
        record = {"step": step, "load": float(load), "force_z_half_pN": field.force_z_half(),
                  "force_z_octant_pN": field.force_z_half() / 4, "jump_max_V": float(np.abs(field.jump).max()),
                  **field.timings}
        if scene["electric"]["applied"] == "uniform":
            record.update(_sphere_errors(scene, load, field))
        output.set("field", _field_info(scene, field))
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


@dataclass
class FixedPoint:
    """Outcome of Algorithm 1 at one voltage: the converged reduced state, the last field, the work it took."""

    converged: bool
    a: np.ndarray
    field: MembraneField | None
    iterations: int
    newton_iterations: int
    changes: list
    reason: str = ""


class CoupledRun:
    """The staggered electro-mechanical scheme (Algorithm 1) with adaptive voltage substepping."""

    def __init__(self, scene: dict, comm=MPI.COMM_WORLD):
        self.scene, self.comm, self.root = scene, comm, comm.rank == 0
        self.surface, self.fit_error = membrane_patch(scene)
        self.model = ShellModel(self.surface, parameter_set(scene["material"]), energy_terms(scene))
        self.field = make_field_solver(scene, self.model.quad, comm)
        self.options, self.max_cuts = newton_options(scene)
        c = scene["coupling"]
        self.tol, self.max_iterations, self.relaxation = c["tolerance"], c["max_iterations"], c["relaxation"]
        self.timings = {"mesh_s": 0.0, "solve_s": 0.0, "traction_s": 0.0, "shell_s": 0.0}
        self.log = None  # callable(str) on the root when verbose

    def shell_loads(self, a, field: MembraneField) -> np.ndarray:
        """Consistent control-point loads of the traction sampled at the current quadrature points (eq. 34)."""
        return traction_loads(self.model.quad, self.model.current_control_points(a), field.traction)

    def fixed_point(self, voltage: float, a: np.ndarray) -> FixedPoint:
        """Algorithm 1 at one voltage from the equilibrium a of the previous one.

        gamma^{j+1} = G(gamma^j): field on gamma^j, then the shell equilibrium under its loads. With Aitken's
        dynamic relaxation the next field is solved on gamma^j + omega_j (G(gamma^j) - gamma^j) instead; omega_1 = 1,
        so a step that converges in two iterations is plain Algorithm 1. Measured on the default scene at 1.75 V:
        the plain iteration flips the central dimple between two shapes (pole at x = 0.93 and 1.18 um) and never
        converges; relaxation damps the flip. Convergence is judged on the unrelaxed update, and the state returned
        is G(gamma^j), in equilibrium with the last computed loads.
        """
        a_j, changes, newton = a, [], 0
        omega, r_prev, observed = 1.0, None, None
        for j in range(1, self.max_iterations + 1):
            field = self.field.solve(self.model.current_surface(a_j), voltage)
            for key in ("mesh_s", "solve_s", "traction_s"):
                self.timings[key] += field.timings[key]
            t0 = time.perf_counter()
            payload = None
            if self.root:  # the shell is small: one rank solves it, the others receive the result
                problem = self.model.with_load_pattern(self.shell_loads(a_j, field))
                a_next, info = solve_with_homotopy(problem, a_j, 1.0, self.options, self.max_cuts)
                payload = (a_next, info.converged, info.iterations, info.reason)
            a_next, converged, iterations, reason = self.comm.bcast(payload)
            self.timings["shell_s"] += time.perf_counter() - t0
            newton += iterations
            if not converged:
                return FixedPoint(False, a, None, j, newton, changes, f"Newton: {reason}")
            x_j = self.model.current_control_points(a_j)
            change = float(np.linalg.norm(self.model.current_control_points(a_next) - x_j) / np.linalg.norm(x_j))
            changes.append(change)
            if change < self.tol:
                self._log(voltage, j, field, change, iterations, None)
                return FixedPoint(True, a_next, field, j, newton, changes)
            observed, previous = self._observables(a_next, field), observed
            if j >= 3 and np.max(np.abs(observed - previous) / np.abs(observed)) < self.tol:
                # The net still moves by more than tol, but diameters and pull are settled to tol: what is left is
                # remeshing noise in the traction (~1e-3) amplified by a soft mode, the inflating central dimples
                # that overtake the rim between 1.75 and 1.875 V in the default scene. Voltage cuts cannot
                # remove it, so the step is accepted on the observables.
                self._log(voltage, j, field, change, iterations, None, "observables settled")
                return FixedPoint(True, a_next, field, j, newton, changes, "observables")
            r = a_next - a_j
            if self.relaxation == "aitken" and r_prev is not None:
                dr = r - r_prev
                omega = float(np.clip(-omega * (r_prev @ dr) / max(dr @ dr, 1e-300), 0.05, 1.0))
            self._log(voltage, j, field, change, iterations, omega if self.relaxation == "aitken" else None)
            a_j, r_prev = self._relaxed(a_j, r, omega), r
        return FixedPoint(False, a, None, self.max_iterations, newton, changes,
                          f"fixed point not converged in {self.max_iterations} iterations (last change "
                          f"{changes[-1]:.2e} > {self.tol:g})")

    def _relaxed(self, a_j, r, omega):
        """a_j + omega r, shortened until every spectrin link is inside the WLC domain (eq. 16_2)."""
        while omega > 1e-3:
            trial = a_j + omega * r
            if self.model.feasible(trial):
                return trial
            omega /= 2
        return a_j + r

    def _observables(self, a, field: MembraneField) -> np.ndarray:
        d = self.model.diameters(a)
        return np.array([d.axial, d.transverse, d.polar, field.force_z_half()])

    def _log(self, voltage, j, field, change, iterations, omega, note=""):
        if self.log:
            relax = "" if omega is None else f"  omega {omega:.3f}"
            self.log(f"    V = {voltage:.4f} V  iteration {j}: F_z(half) {field.force_z_half():8.3f} pN  "
                     f"change {change:.2e}  newton {iterations}{relax}{'  ' + note if note else ''}")

    def advance(self, v_from: float, target: float, a: np.ndarray):
        """From an equilibrium at v_from to one at target, halving the increment when a fixed point fails."""
        increment, cuts, v = target - v_from, 0, v_from
        iterations, newton, substeps, last = 0, 0, 0, None
        while v < target:
            trial = min(v + increment, target)
            fp = self.fixed_point(trial, a)
            iterations += fp.iterations
            newton += fp.newton_iterations
            if not fp.converged:
                cuts += 1
                if cuts > self.max_cuts:
                    raise RunFailed(f"voltage step to {target:g} V failed after {self.max_cuts} cuts at "
                                    f"{trial:g} V ({fp.reason}); last converged voltage {v:g} V")
                increment /= 2
                if self.log:
                    self.log(f"    cut: {fp.reason}; retrying with increment {increment:.4g} V")
                continue
            a, v, last, substeps, cuts = fp.a, trial, fp, substeps + 1, 0
        return a, last.field, {"fixed_point_iterations": iterations, "newton_iterations": newton,
                               "substeps": substeps, "changes": last.changes,
                               "criterion": last.reason or "control_net"}


def run_coupled(scene: dict, out: Path, resume: bool = False, verbose: bool = True, stop_after: int | None = None):
    """16 voltage steps to V_max (Sec. 5.2); every converged step is on disk as it completes."""
    comm = MPI.COMM_WORLD
    run = CoupledRun(scene, comm)
    model, root = run.model, run.root
    output = RunOutput(out, scene, resume=resume) if root else None
    first, v, a = (load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))) \
        if root else (None, None, None)
    first, v, a = comm.bcast((first, v, a))
    writer = None
    if root:
        del output.steps[first:]
        output.results.pop("stopped", None)
        if resume:
            run.field.restore_base(run.surface, saved_array(output.folder, FIELD_MESH_BASE))
        output.set("mechanics", mechanics_info(scene, model, run.fit_error))
        writer = SurfaceWriter(output, run.surface, n_grid=41)
        if first == 0:
            writer.entries = []
            writer.write(0, 0.0, run.surface.control_points)
        if verbose:
            run.log = lambda line: print(line, flush=True)
            m = scene["field_mesh"]
            print(f"[coupled] shell p={scene['discretization']['degree']} n={run.surface.shape[0]} "
                  f"dofs={model.n_dof}; field {m['element']} membrane size {m['membrane_size_um']} um; "
                  f"{comm.size} rank(s); tolerance {run.tol:g}", flush=True)
    targets = _loads(scene)
    try:
        for step, target in enumerate(targets[first:], start=first + 1):
            if stop_after is not None and step > stop_after:
                break
            t_step = time.perf_counter()
            a, field, work = run.advance(v, target, a)
            v = target
            samples = _grid_traction(writer, field, model.current_surface(a), comm)
            write_potential(field.solution, Path(out) / f"potential_{step:03d}.vtu")
            if not root:
                continue
            d = model.diameters(a)
            field.write_csv(output.folder / f"membrane_{step:03d}.csv")
            record = {"step": step, "load": float(v), "axial_um": d.axial, "transverse_um": d.transverse,
                      "polar_um": d.polar, "force_z_half_pN": field.force_z_half(),
                      "fixed_point_iterations": work["fixed_point_iterations"],
                      "newton_iterations": work["newton_iterations"], "substeps": work["substeps"],
                      "fixed_point_changes": work["changes"], "fixed_point_criterion": work["criterion"],
                      "wall_s": time.perf_counter() - t_step,
                      "surface_file": writer.write(step, v, model.current_control_points(a),
                                                   {"traction_Pa": samples}),
                      **{k: round(t, 4) for k, t in run.timings.items()}, **run.field.counts}
            output.set("field", _field_info(scene, field))
            output.add_step(record)
            base = run.field.base
            save_state(output.folder, step, v, a, **({FIELD_MESH_BASE: base} if base is not None else {}))
            if verbose:
                print(f"[coupled] step {step:2d}/{len(targets)}  V = {v:5.3f} V  fixed-point {record['fixed_point_iterations']}"
                      f"  axial {d.axial:6.3f}  transverse {d.transverse:5.3f}  polar {d.polar:5.3f} um  "
                      f"F_z(half) {record['force_z_half_pN']:7.2f} pN  {output.elapsed():7.1f} s", flush=True)
    except RunFailed as err:
        if root:
            output.set("stopped", str(err))  # where and why, beside the converged steps
        raise
    finally:
        if root and output.steps:
            plot_diameters(output.folder / "diameters.png", output.steps, "top electrode voltage [V]",
                           extra=("force_z_half_pN", "half-cell z-force [pN]"),
                           reference={"paper, 2 V": ([2.0] * 3, [PAPER_2V[k] for k in
                                                                 ("axial_um", "transverse_um", "polar_um")])})
            output.set("timings", {**run.timings, **run.field.counts})
    if root and verbose:
        print(f"[coupled] done in {output.elapsed():.1f} s -> {output.folder}", flush=True)
    return output


def _grid_traction(writer, field: MembraneField, surface, comm) -> np.ndarray | None:
    """The traction at the ParaView grid of the current surface (a collective call: every rank takes part)."""
    if field.stats.get("method") == "iga":
        return iga_grid_traction(writer, field, comm)
    points = normals = None
    if comm.rank == 0:
        x, xu, xv = surface.derivatives(writer.u, writer.v)[:3]
        n = np.cross(xu, xv)
        norm = np.linalg.norm(n, axis=1)
        # the collapsed pole row has no normal of its own: the axis is the surface normal there
        n = np.where(norm[:, None] > 1e-12, n / np.maximum(norm, 1e-300)[:, None], [1.0, 0.0, 0.0])
        points, normals = x, n
    return membrane_traction(field.solution, points, normals)["traction"]
