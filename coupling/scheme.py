"""Scenes with the electric effect: the field around a fixed membrane, or the staggered electro-mechanical scheme.

Algorithm 1 (Sec. 4): for each voltage step, repeat {the field on the current membrane and its Maxwell-stress
tractions at the shell's quadrature points (either method behind coupling.fields.interface: FEM, a gmsh mesh and
dolfinx on all ranks; IGA, NURBS patches on rank 0), consistent control-point loads (eq. 34), shell equilibrium
under those loads from the last iterate (rank 0, broadcast)} until ||gamma^{j+1} - gamma^j|| / ||gamma^j|| < tol. A step whose fixed point or Newton solve fails is
cut in half (adaptive substepping), at most `solver.max_cuts` times in a row.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from mpi4py import MPI

from coupling.acceleration import make_acceleration
from coupling.errors import RunFailed
from coupling.stabilisation import NoSpring, SoftModeSpring
from coupling.fields.factory import make_field_solver
from coupling.fields.interface import WARM_STATE, MembraneField, exact_sphere, field_info
from coupling.materials import parameter_set
from coupling.membrane_norms import relative_l2
from coupling.measured import measured_diameters
from coupling.model import energy_terms, mechanics_info, membrane_patch, newton_options, state_record
from coupling.state import load_state, save_state, saved_array, saved_arrays
from coupling.ranks import wait_for_root
from coupling.stops import step_commit
from coupling.surfaces import SurfaceWriter, write_rest
from coupling.outputs import DiametersPlotter, RunOutput
from coupling.writer import FileWriter
from coupling.scene import Scene, typed
from shell_iga.loads import traction_loads
from shell_iga.model import ShellModel
from shell_iga.newton import NewtonOptions, solve_equilibrium, solve_pseudo_transient, solve_with_homotopy
from shell_iga.quadrature import gauss_quadrature

PAPER_2V = {"axial_um": 12.05, "transverse_um": 5.56, "polar_um": 1.90, "force_z_half_pN": 140.8}
FIELD_MESH_BASE = "field_mesh_base"  # state.npz entry: the control net the moving field mesh was made on
ACCELERATION_STATE = ("iqn_counts", "iqn_V", "iqn_W")  # state.npz entries: the secants IQN-ILS reuses
PREVIOUS_STATE = ("previous_load", "previous_a")  # and the converged state before the last (the predictor's)
SPRING_STATE = ("spring_measured",)  # the last probed field stiffness, from which the spring predicts the next
JUMP_COLUMNS = ("jump_re_V", "jump_im_V")  # surface point data odd in z (coupling.outputs.mirrored_cell_surface)


def _loads(scene: Scene) -> np.ndarray:
    e = scene.electric
    top = e.voltage_V if e.applied == "electrodes" else e.field_V_per_m
    return np.linspace(0.0, top, e.steps + 1)[1:]


def run_electric(scene, out: Path, resume: bool = False, verbose: bool = True, stop_after: int | None = None,
                 resumed_with: dict | None = None):
    """The electric scene (a Scene, or its resolved dict): coupled when it has mechanics, else the field alone."""
    scene = typed(scene)
    if set(energy_terms(scene)):
        return run_coupled(scene, out, resume, verbose, stop_after, resumed_with)
    return run_field(scene, out, resume, verbose, stop_after, resumed_with)


def run_field(scene: Scene, out: Path, resume: bool = False, verbose: bool = True, stop_after: int | None = None,
              resumed_with: dict | None = None):
    """The field around a fixed membrane at each load level (sphere_field, rbc_field). The levels are independent,
    so a resumed run solves those not yet on disk."""
    comm = MPI.COMM_WORLD
    surface, fit_error = membrane_patch(scene)
    quad = gauss_quadrature(surface)
    solver = make_field_solver(scene, quad, comm)
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with) if comm.rank == 0 else None
    writer = None
    if comm.rank == 0:
        output.set("mechanics", {"degree": scene.discretization.degree,
                                 "ctrl_per_dir": scene.discretization.ctrl_per_dir,
                                 "n_ctrl": int(surface.n_ctrl), "n_dof": 0, "fit_error_um": float(fit_error)})
        writer = SurfaceWriter(output, surface, scene.output.surface_samples_per_element)
    first = comm.bcast(len(output.steps) if comm.rank == 0 else None)
    unit = "V" if scene.electric.applied == "electrodes" else "V/m"
    targets = _loads(scene)
    try:
        for step, load in enumerate(targets[first:stop_after], start=first + 1):
            field = solver.solve(surface, load)
            solver.write_potential(field.solution, Path(out) / f"potential_{step:03d}.vtu")
            samples = _grid_samples(writer, solver, field, surface, comm)
            if comm.rank != 0:
                continue
            field.write_csv(output.folder / f"membrane_{step:03d}.csv")
            record = {"step": step, "load": float(load), "force_z_half_pN": field.force_z_half(),
                      "force_z_octant_pN": field.force_z_half() / 4, "jump_max_V": float(np.abs(field.jump).max()),
                      **field.timings,
                      "surface_file": writer.write(step, load, surface, samples, odd_in_z=JUMP_COLUMNS)}
            if scene.electric.applied == "uniform":
                record.update(_sphere_errors(scene, load, field))
            output.set("field", field_info(solver, field, comm.size))
            output.add_step(record)
            if verbose:
                extra = "".join(f"  {k} {record[k]:.3g}" for k in ("jump_rel_l2", "traction_rel_l2") if k in record)
                print(f"[field] step {step} load {load:g} {unit}  dofs {field.stats['n_dof']}  "
                      f"F_z(half) {record['force_z_half_pN']:.4g} pN{extra}  mesh {field.timings['mesh_s']:.2f} s  "
                      f"solve {field.timings['solve_s']:.2f} s  {output.elapsed():.1f} s", flush=True)
    except RunFailed as err:
        if comm.rank == 0:
            output.set("stopped", str(err))  # where and why, beside the solved levels
        raise
    if comm.rank == 0:
        output.finish(len(targets), "field", verbose)
    return output


def _sphere_errors(scene: Scene, load: float, field: MembraneField) -> dict:
    """Relative L2 errors over the membrane against the exact single-shell solution."""
    exact = exact_sphere(scene, load)
    jump_exact, f_exact = exact.jump(field.points), exact.traction(field.points)
    return {"jump_rel_l2": relative_l2(field.area, field.jump, jump_exact),
            "traction_rel_l2": relative_l2(field.area, field.traction, f_exact)}


@dataclass(frozen=True)
class SchemeSettings:
    """What Algorithm 1 is told by the scene ([coupling] and the shell's [solver]), read once: the coupled run
    takes this, not the scene's dict."""

    tolerance: float  # on the control net's relative change
    max_iterations: int  # fixed-point iterations per voltage
    acceleration: str  # coupling.acceleration: iqn-ils, aitken or none
    reuse: int | None  # converged steps whose secants IQN-ILS keeps (None: another acceleration)
    stabilisation: bool  # the soft-mode spring (coupling.stabilisation)
    probe_below: float  # probe its stiffness only where |mu_1| < probe_below |l predicted| (0: every step)
    fallback: str  # where Newton fails: pseudo-transient or homotopy
    newton: NewtonOptions
    max_cuts: int  # halvings of a load (shell) or voltage (coupled) step

    @classmethod
    def from_scene(cls, scene) -> "SchemeSettings":
        scene = typed(scene)
        c = scene.coupling
        newton, max_cuts = newton_options(scene)
        return cls(c.tolerance, c.max_iterations, c.acceleration, c.reuse, c.stabilisation, c.probe_below,
                   scene.solver.fallback, newton, max_cuts)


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


def coupled_shell(scene: Scene):
    """(model, reference surface, fit error [um]) of the shell discretization.method names: the IGA shell on the
    scene's patch, or the triangle shell (shell_fem; its surface the reference nodes, which are on the exact cell)."""
    if scene.discretization.method == "fem":
        from coupling.mechanics_fem import electric_fem_model

        model = electric_fem_model(scene)
        return model, model.surface, 0.0
    surface, fit_error = membrane_patch(scene)
    return ShellModel(surface, parameter_set(scene.material), energy_terms(scene)), surface, fit_error


def _shell_outputs(scene: Scene, run, output: RunOutput):
    """results.json's mechanics, the surface writer and the log's name of the coupled run's shell."""
    samples = scene.output.surface_samples_per_element
    if scene.discretization.method == "fem":
        from coupling.mechanics_fem import FemSurfaceWriter, fem_mechanics_info

        return (fem_mechanics_info(scene, run.model), FemSurfaceWriter(output, run.model, samples > 0),
                f"fem n={scene.discretization.fem_elements_per_edge} nodes={run.model.mesh.n_nodes}")
    return (mechanics_info(scene, run.model, run.fit_error), SurfaceWriter(output, run.surface, samples, run.model),
            f"p={scene.discretization.degree} n={run.surface.shape[0]}")


class CoupledRun:
    """The staggered electro-mechanical scheme (Algorithm 1) with adaptive voltage substepping."""

    def __init__(self, scene, comm=MPI.COMM_WORLD):
        # the scene (a Scene, or its resolved dict) builds the pieces (membrane patch, shell, field solver); the
        # scheme reads only its settings
        scene = typed(scene)
        self.comm, self.root = comm, comm.rank == 0
        self.model, self.surface, self.fit_error = coupled_shell(scene)
        self.field = make_field_solver(scene, self.model.quad, comm)
        settings = SchemeSettings.from_scene(scene)
        self.options, self.max_cuts = settings.newton, settings.max_cuts
        self.tol, self.max_iterations = settings.tolerance, settings.max_iterations
        self.acceleration = make_acceleration(settings.acceleration, settings.reuse)
        self.fallback, self.drag = settings.fallback, self.model.drag_matrix()
        self.spring = SoftModeSpring(probe_below=settings.probe_below) if settings.stabilisation else NoSpring()
        # the field's parts summed over the run: mesh, solve, traction, and the method's own split of the solve
        self.field_parts = ("mesh_s", "solve_s", "traction_s") + self.field.solve_split
        # mode_s: the spring's eigensolves; probe_s: its probes' field solves (also in the field's parts)
        self.timings = {**dict.fromkeys(self.field_parts, 0.0), "shell_s": 0.0, "mode_s": 0.0, "probe_s": 0.0}
        self.probes = 0  # field solves that measured a spring's stiffness (beside the fixed-point iterations')
        self.previous = None  # (voltage, state) converged before the last one: the predictor's second point
        self.log = None  # callable(str) on the root when verbose

    def saved_previous(self) -> dict:
        return {} if self.previous is None else {"previous_load": self.previous[0], "previous_a": self.previous[1]}

    def restore_previous(self, saved: dict):
        if "previous_a" in saved:
            self.previous = (float(saved["previous_load"]), np.array(saved["previous_a"]))

    def counts(self) -> dict:
        return {**self.field.counts, "spring_probes": self.probes}

    def shell_loads(self, a, field: MembraneField) -> np.ndarray:
        """Consistent control-point loads of the traction sampled at the current quadrature points (eq. 34)."""
        return traction_loads(self.model.quad, self.model.current_control_points(a), field.traction)

    def fixed_point(self, voltage: float, a: np.ndarray, start: np.ndarray | None = None) -> FixedPoint:
        """Algorithm 1 at one voltage from the equilibrium a of the previous one.

        x_{j+1} from x_j and G(x_j) (field on x_j, then the shell equilibrium under its loads from x_j) by the scene's
        acceleration (coupling.acceleration). Converged when the control net's relative change |G(x_j) - x_j| falls
        below the tolerance (the paper's criterion); the state returned is G(x_j), in equilibrium with the last
        computed loads. Measured on the default scene at 1.75 V: the plain iteration flips the central dimple between
        two shapes (pole at x = 0.93 and 1.18 um) and never converges.
        """
        x = a if start is None else start
        self.acceleration.new_step()
        if self.root:
            t0 = time.perf_counter()
            self.spring.new_step(self.model, x, voltage)
            self.timings["mode_s"] += time.perf_counter() - t0
        changes, newton, generation = [], 0, None
        for j in range(1, self.max_iterations + 1):
            field = self.field.solve(self.model.current_surface(x), voltage, step_start=j == 1,
                                     ahead=self._probed_surface(x) if j == 1 else None)
            if generation is not None and self.field.generation != generation:
                self.acceleration.map_changed()  # a new mesh mid-step: G has jumped, take no secant across it
            generation = self.field.generation
            for key in self.field_parts:
                self.timings[key] += field.timings[key]
            if j == 1:
                self._stiffen(x, field, voltage)
            t0 = time.perf_counter()
            payload = None
            if self.root:  # the shell is small: one rank solves it, the others receive the result
                g, info = self.shell_solve(x, field)
                payload = (g, info.converged, info.iterations, info.reason)
            wait_for_root(self.comm, poll_s=0.001)  # asleep, not spinning: the core is free for a mesh built ahead
            g, converged, iterations, reason = self.comm.bcast(payload)
            self.timings["shell_s"] += time.perf_counter() - t0
            newton += iterations
            if not converged:
                return FixedPoint(False, a, None, j, newton, changes, f"shell: {reason}")
            x_j = self.model.current_control_points(x)
            change = float(np.linalg.norm(self.model.current_control_points(g) - x_j) / np.linalg.norm(x_j))
            changes.append(change)
            self._log(voltage, j, field, change, iterations)
            if change < self.tol:
                self.acceleration.step_converged()
                return FixedPoint(True, g, field, j, newton, changes)
            x = self._feasible_toward(g, self.acceleration.next(x, g))
        return FixedPoint(False, a, None, self.max_iterations, newton, changes,
                          f"fixed point not converged in {self.max_iterations} iterations (last change "
                          f"{changes[-1]:.2e} > {self.tol:g})")

    def shell_solve(self, x, field: MembraneField):
        """The shell's equilibrium under the frozen loads of field, from x, with the soft-mode spring anchored at x
        (coupling.stabilisation): Newton, and where it fails the scene's fallback (solver.fallback)."""
        problem = self.spring.problem(self.model.with_load_pattern(self.shell_loads(x, field)), x)
        g, info = solve_equilibrium(problem, x, 1.0, self.options)
        if not info.converged and self.fallback == "homotopy":
            g, info = solve_with_homotopy(problem, x, 1.0, self.options, self.max_cuts)
        elif not info.converged:
            g, pt = solve_pseudo_transient(problem, x, 1.0, self.drag, self.options)
            info = replace(pt, iterations=info.iterations + pt.iterations, reason=f"Newton: {info.reason}; {pt.reason}")
        return g, info

    def _probed_surface(self, x):
        """Rank 0: the surface the step's probe (_stiffen) will solve on, or None (no probe, or another rank)."""
        if self.root and self.spring.mode is not None and self.spring.wants_probe():
            return self.model.current_surface(x + self.spring.probe(self.model))
        return None

    def _stiffen(self, x, field: MembraneField, voltage: float):
        """The step's spring stiffness from the loads at x and at x + eps phi (a collective call)."""
        probe = self.comm.bcast(self.spring.probe(self.model) if self.root and self.spring.mode is not None
                                and self.spring.wants_probe() else None)
        if probe is None:
            return
        generation = self.field.generation
        t0 = time.perf_counter()
        probed = self.field.solve(self.model.current_surface(x + probe), voltage, step_start=False, same_mesh=True)
        self.timings["probe_s"] += time.perf_counter() - t0
        self.probes += 1
        for key in self.field_parts:
            self.timings[key] += probed.timings[key]
        if self.root and self.field.generation == generation:  # a broken mesh replaced: no difference to take
            q = self.model.T_t @ self.shell_loads(x, field)
            self.spring.measure(probe, q, self.model.T_t @ self.shell_loads(x + probe, probed))

    def _feasible_toward(self, g, proposal):
        """proposal, or the point of the segment from G(x_j) (an equilibrium, so feasible) to it nearest to it
        where every spectrin link is inside the WLC domain (eq. 16_2), halving."""
        s = 1.0
        while s > 1e-3:
            trial = g + s * (proposal - g)
            if self.model.feasible(trial):
                return trial
            s /= 2
        return g

    def _log(self, voltage, j, field, change, iterations):
        if self.log:
            self.log(f"    V = {voltage:.4f} V  iteration {j}: F_z(half) {field.force_z_half():8.3f} pN  "
                     f"change {change:.2e}  newton {iterations}  mesh {self.field.generation}"
                     f"{self.spring.describe()}")

    def predict(self, v, a, target):
        """The first iterate at target: the secant through the last two converged states in V^2 (the loads scale
        with V^2), its step no longer than the last one (from rest the secant would quadruple the first step's
        deformation, which an IGA field patch measured degenerate), where it keeps every link inside the WLC
        domain, else a itself."""
        if self.previous is None or self.previous[0] == v:
            return a
        v_prev, a_prev = self.previous
        trial = a + min((target ** 2 - v ** 2) / (v ** 2 - v_prev ** 2), 1.0) * (a - a_prev)
        return trial if self.model.feasible(trial) else a

    def advance(self, v_from: float, target: float, a: np.ndarray):
        """From an equilibrium at v_from to one at target, halving the increment when a fixed point fails."""
        increment, cuts, v = target - v_from, 0, v_from
        iterations, newton, substeps, last = 0, 0, 0, None
        while v < target:
            trial = min(v + increment, target)
            fp = self.fixed_point(trial, a, self.predict(v, a, trial))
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
            self.previous = (v, a)
            a, v, last, substeps, cuts = fp.a, trial, fp, substeps + 1, 0
        return a, last.field, {"fixed_point_iterations": iterations, "newton_iterations": newton,
                               "substeps": substeps, "changes": last.changes,
                               "criterion": last.reason or "control_net"}


def run_coupled(scene: Scene, out: Path, resume: bool = False, verbose: bool = True, stop_after: int | None = None,
                resumed_with: dict | None = None):
    """16 voltage steps to V_max (Sec. 5.2); every converged step is on disk as it completes. Each step's record
    holds that step's own work (seconds, meshes); results.json's timings are their sums over the run."""
    comm = MPI.COMM_WORLD
    run = CoupledRun(scene, comm)
    model, root = run.model, run.root
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with) if root else None
    first, v, a = (load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))) \
        if root else (None, None, None)
    first, v, a = comm.bcast((first, v, a))
    writer = None
    if root:
        if resume:
            run.field.restore_base(run.surface, saved_array(output.folder, FIELD_MESH_BASE))
        output.results["mechanics"], writer, shell = _shell_outputs(scene, run, output)
        write_rest(output, writer, model, force_z_half_pN=0.0, fixed_point_iterations=0, newton_iterations=0)
        output.flush()
        if verbose:
            run.log = lambda line: print(line, flush=True)
            m, r = scene.field_mesh, scene.field_iga
            field = (f"IGA p={r.degree}, {r.elements_uv} elements per direction" if r else
                     f"{m.element} membrane size {m.membrane_size_um} um")
            print(f"[coupled] shell {shell} dofs={model.n_dof}; field {field}; "
                  f"{comm.size} rank(s); tolerance {run.tol:g}", flush=True)
    if resume:  # the acceleration's secant history and the predictor's second point live on every rank
        saved = comm.bcast(saved_arrays(output.folder, ACCELERATION_STATE + PREVIOUS_STATE + SPRING_STATE
                                        + WARM_STATE) if root else None)
        run.acceleration.restore({k: saved[k] for k in ACCELERATION_STATE if k in saved})
        run.restore_previous(saved)
        run.spring.restore(saved)
        run.field.restore_warm(saved)
    targets = _loads(scene)
    # matplotlib loads beside the run, not at its end: the plot of a default run then takes 1.3-1.5 s at the end
    # instead of 2.2-2.35 s in-process (load 9, docs/coupled_floor.md); the PNG is the same file
    plotter = DiametersPlotter() if root else None
    # the per-step files by a child of rank 0 on 2 ranks (coupling.writer), drained at every stop and at the end
    files = FileWriter(child=comm.size > 1) if root else None
    if root:
        writer.files = files
    try:
        for step, target in enumerate(targets[first:stop_after], start=first + 1):
            t_step = time.perf_counter()
            work_before = {**run.timings, **run.counts()}
            a, field, work = run.advance(v, target, a)
            v = target
            surface = model.current_surface(a)
            samples = _grid_samples(writer, run.field, field, surface, comm)
            run.field.write_potential(field.solution, Path(out) / f"potential_{step:03d}.vtu", files)
            warm = run.field.warm_state()  # the next step's first field solve starts there, a resumed run's too
            if not root:
                continue
            field.write_csv(output.folder / f"membrane_{step:03d}.csv", files)
            record = {**state_record(model, step, v, a), "force_z_half_pN": field.force_z_half(),
                      "fixed_point_iterations": work["fixed_point_iterations"],
                      "newton_iterations": work["newton_iterations"], "substeps": work["substeps"],
                      "fixed_point_changes": work["changes"], "fixed_point_criterion": work["criterion"],
                      "surface_file": writer.write(step, v, surface, samples, odd_in_z=JUMP_COLUMNS),
                      **{k: total - work_before[k] for k, total in {**run.timings, **run.counts()}.items()},
                      "wall_s": time.perf_counter() - t_step}
            output.results["field"] = field_info(run.field, field, comm.size)
            output.results["timings"] = {k: sum(s[k] for s in output.steps + [record]) for k in work_before}
            base = run.field.base
            with step_commit():
                output.add_step(record)
                save_state(output.folder, step, v, a, **({FIELD_MESH_BASE: base} if base is not None else {}),
                           **run.acceleration.saved(), **run.saved_previous(), **run.spring.saved(), **warm)
            if verbose:
                print(f"[coupled] step {step:2d}/{len(targets)}  V = {v:5.3f} V  "
                      f"fixed-point {record['fixed_point_iterations']}  axial {record['axial_um']:6.3f}  transverse {record['transverse_um']:5.3f}  "
                      f"polar {record['polar_um']:5.3f} um  F_z(half) {record['force_z_half_pN']:7.2f} pN  "
                      f"{output.elapsed():7.1f} s", flush=True)
    except RunFailed as err:
        if root:
            output.set("stopped", str(err))  # where and why, beside the converged steps
        raise
    finally:
        if root:
            files.close()
            plotter.plot(output.folder / "diameters.png", output.rows(), "top electrode voltage [V]",
                         extra=("force_z_half_pN", "half-cell z-force [pN]"),
                         reference={"paper, 2 V": ([2.0] * 3, [PAPER_2V[k] for k in
                                                               ("axial_um", "transverse_um", "polar_um")])},
                         measured=measured_diameters(scene),
                         extra_reference={"paper, 2 V: 140.8 pN": ([2.0], [PAPER_2V["force_z_half_pN"]])})
            output.flush()
    if root:
        output.finish(len(targets), "coupled", verbose)
    return output


def _grid_samples(writer, solver, field: MembraneField, surface, comm) -> dict | None:
    """The traction and the jump at the ParaView grid of the surface, on rank 0 (a collective call: every rank
    takes part; None where nothing is written)."""
    if not comm.bcast(writer is not None and writer.enabled and writer.u is not None):
        return None
    grid = np.column_stack([writer.u, writer.v]) if comm.rank == 0 else None
    sample = solver.sample(field.solution, surface, grid)
    if comm.rank != 0:
        return None
    return {"traction_Pa": sample["traction"], JUMP_COLUMNS[0]: sample["jump"].real,
            JUMP_COLUMNS[1]: sample["jump"].imag}
