"""The mechanics-only experiment: optical tweezers (paper Sec. 5.1), load steps of the bead force to F.

Imports shell_iga only: a scene without the electric effect never touches gmsh, dolfinx or MPI.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.materials import parameter_set
from coupling.measured import measured_diameters
from coupling.model import energy_terms, mechanics_info, membrane_patch, newton_options, state_record
from coupling.outputs import DiametersPlotter, RunOutput
from coupling.scene import Scene, SceneError, typed
from coupling.state import load_state, save_state
from coupling.stops import step_commit
from coupling.surfaces import SurfaceWriter, write_rest
from shell_iga.bead import PoleRingError, RigidBeadModel, bead_axis_bead_model, edge_measures, rigid_bead_model
from shell_iga.bead_patch import edge_knot
from shell_iga.model import ShellModel, tweezers_model
from shell_iga.newton import LoadStepError, TangentSolver, follow_load_path, lowest_eigenpairs, minimise_energy

PAPER_AXIAL_200PN = 15.894  # um, Sec. 5.1 converged k-refinement value


def iga_tweezers_setup(scene: Scene) -> tuple:
    """The IGA shell of a tweezers scene: (model, results.json "mechanics", the surface writer of a RunOutput, the
    resolution for the log line)."""
    surface, fit_error = membrane_patch(scene)
    tw = scene.tweezers
    if scene.discretization.grade_toward == "contact_knot":  # the cap u <= u_e of the patch about the bead axis
        model = bead_axis_bead_model(surface, parameter_set(scene.material), energy_terms(scene),
                                     edge_knot(tw.contact_diameter_um, scene.geometry.radius_um))
    else:
        build = rigid_bead_model if tw.contact == "rigid" else tweezers_model
        try:
            model = build(surface, parameter_set(scene.material), energy_terms(scene),
                          contact_diameter_um=tw.contact_diameter_um)
        except PoleRingError:
            # the glued set is every control point whose support meets the contact; with few spans (7 x 7 at p = 5:
            # 2 a direction) that reaches the pole's ring of the polar patch, i.e. nearly the whole octant
            d = scene.discretization
            raise SceneError(f"discretization.ctrl_per_dir = {d.ctrl_per_dir}: at degree {d.degree} the control "
                             f"points glued to the rigid bead reach the pole of the patch (too few knot spans); add "
                             f"control points or set discretization.grade_toward = 'contact_knot'") from None
    return (model, mechanics_info(scene, model, fit_error),
            lambda output: SurfaceWriter(output, surface, scene.output.surface_samples_per_element, model),
            f"p={scene.discretization.degree} n={surface.shape[0]}x{surface.shape[1]}")


def run_tweezers(scene: Scene | dict, out: Path, resume: bool = False, verbose: bool = True,
                 stop_after: int | None = None, resumed_with: dict | None = None,
                 setup=iga_tweezers_setup) -> RunOutput:
    """16 load steps of the bead force to F (Sec. 5.1); each converged step is written as it completes. setup(scene)
    builds the shell (iga_tweezers_setup; coupling.mechanics_fem for discretization.method = "fem"). scene: a Scene,
    or the resolved dict (api.load_scene's), typed here once."""
    t_start = time.perf_counter()
    scene = typed(scene)
    tw = scene.tweezers
    model, info, surface_writer, resolution = setup(scene)
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with)
    output.results["mechanics"] = info
    surfaces = surface_writer(output)
    write_rest(output, surfaces, model, newton_iterations=0)
    output.flush()
    first, load0, a0 = load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))
    loads = np.linspace(0.0, tw.force_pN, tw.steps + 1)[first + 1:(stop_after or tw.steps) + 1]
    options, max_cuts = newton_options(scene)
    clock = {"t": time.perf_counter(), "step": first, "a": a0, "previous": (load0, a0)}
    if verbose:
        print(f"[tweezers] {resolution} dofs={model.n_dof} terms={','.join(energy_terms(scene))} "
              f"set={scene.material.parameter_set} setup {time.perf_counter() - t_start:.2f} s", flush=True)

    def on_step(load, a, info):
        clock["step"] += 1
        step, clock["a"], clock["previous"] = clock["step"], a, (load, a)
        record = {**state_record(model, step, load, a), **bead_record(model, a), "newton_iterations": info.iterations,
                  "surface_file": surfaces.write(step, load, model.current_surface(a))}
        now = time.perf_counter()
        record["wall_s"] = now - clock["t"]
        clock["t"] = now
        with step_commit():
            output.add_step(record)
            save_state(output.folder, step, load, a)
        if verbose:
            print(f"[tweezers] step {step:2d}/{tw.steps}  F = {load:7.2f} pN  axial {record['axial_um']:7.3f}  "
                  f"transverse {record['transverse_um']:6.3f}  polar {record['polar_um']:6.3f} um  "
                  f"newton {info.iterations:2d}  {output.elapsed():6.2f} s", flush=True)

    def on_cut(trial, cuts, info):
        if verbose:
            print(f"[tweezers]   F = {trial:.4g} pN not reached ({info.reason}); cut {cuts} of at most {max_cuts}: "
                  f"half the increment", flush=True)

    plotter = DiametersPlotter()  # matplotlib loads beside the solve; started where nothing can fail before plot()
    try:
        start, pending = (load0, a0), loads
        while True:
            try:
                # Euler's predictor, the chord step and the round-off stop: 65-71 Newton iterations instead of 84-94
                # on 16 to 40 control points, states within 8e-10 um of the equilibria (the secant's: up to 3.5e-8;
                # docs/bead_contact.md section 3b)
                # min_step: an increment max_cuts halvings below the scene's step that fails ends the run (a limit
                # point, where the halvings never come max_cuts in a row)
                follow_load_path(model, start[1], pending, on_step=on_step, options=options, load0=start[0],
                                 max_cuts=max_cuts, on_cut=on_cut, predictor="tangent",
                                 min_step=tw.force_pN / tw.steps * 2.0 ** -max_cuts)
                break
            except LoadStepError as err:
                # the IGA traction contact's failure is named by the tip, the glued bead's stall by its limit point
                # (the FEM shell says Newton's)
                traction_iga = isinstance(model, ShellModel) and not isinstance(model, RigidBeadModel)
                if traction_iga:
                    named = tip_collapse(model, err)
                elif isinstance(model, RigidBeadModel):
                    named = limit_point(model, err, tw.contact, clock["previous"])
                else:
                    named = str(err)
                fold = named.startswith(LIMIT_POINT)
                if fold and scene.solver.limit_points == "jump":
                    target = float(pending[pending > err.load][0])
                    a, jump, minimised = snap_through(model, err, target, options, scene)
                    if minimised.converged:
                        output.results.setdefault("snap_throughs", []).append(jump)
                        if verbose:
                            edge = (f"edge a/A {jump['edge_min_area_ratio_before']} -> "
                                    f"{jump['edge_min_area_ratio_after']}, " if "edge_min_area_ratio_after" in jump
                                    else "")
                            print(f"[tweezers]   limit point near {err.load:.6g} pN: the energy minimiser at "
                                  f"{target:g} pN jumps to the far branch in {jump['iterations']} factorisations, "
                                  f"energy -{jump['energy_drop_pN_um']:.4g} pN um, {edge}{jump['wall_s']:.2f} s",
                                  flush=True)
                        on_step(target, a, minimised)
                        start, pending = (target, a), pending[pending > target]
                        continue
                    named = f"{named}; the energy minimiser at {target:g} pN: {minimised.reason}"
                reason = f"{named} (loads in pN)"
                output.set("stopped", reason)  # where and why, beside the converged steps
                # what to try: shorter increments from the start (a new run: tweezers.steps changes the problem's
                # steps), or more halvings of this one (solver.max_cuts may change on --resume); neither passes a
                # limit point
                hint = ("load steps end at a limit point: more steps or cuts only come closer to it" + (
                    f"; the energy minimiser jumps past it (--resume {output.folder} --set solver.limit_points=jump)"
                    if scene.solver.limit_points == "stop" else "") if fold else
                        f"try more load steps in a new run (--set tweezers.steps={2 * tw.steps}) or more cuts "
                        f"(--resume {output.folder} --set solver.max_cuts={max_cuts + 4})")
                raise RunFailed(f"tweezers stopped: {reason}; {len(output.steps)} converged steps kept in "
                                f"{output.folder}; {hint}") from None
    finally:
        plotter.plot(output.folder / "diameters.png", output.rows(), "bead force F [pN]",
                     reference={"paper, 200 pN": ([200.0], [PAPER_AXIAL_200PN])}
                     if scene.geometry.shape == "rbc" else None, measured=measured_diameters(scene))
        output.flush()
    if isinstance(model, RigidBeadModel) and output.steps:
        output.set("contact", contact_distribution(model, clock["a"]))
    output.finish(tw.steps, "tweezers", verbose)
    return output


def bead_record(model: ShellModel, a: np.ndarray) -> dict:
    """The rigid bead's displacement and the contact's total reaction on the whole cell's bead (4 octants)."""
    if not isinstance(model, RigidBeadModel):
        return {}
    return {"bead_displacement_um": model.bead_displacement(a), "contact_reaction_pN": 4 * model.reaction_resultant(a)}


def contact_distribution(model: RigidBeadModel, a: np.ndarray) -> dict:
    """The reaction's distribution over the glued control points of the octant: their reference positions and the
    forces the bead exerts on them [pN] (z: the pull; x, y: the bead holding the membrane against its necking)."""
    reactions = model.contact_reactions(a)
    X = model.X.reshape(-1, 3)[model.rigid]
    return {"rigid_control_points": int(len(model.rigid)), "bead_displacement_um": model.bead_displacement(a),
            "reaction_pN": 4 * model.reaction_resultant(a), "reference_xyz_um": X.tolist(),
            "reaction_xyz_pN": reactions.tolist()}


LIMIT_POINT = "the load path has a limit point"
"""How limit_point's message begins: the driver's sign to jump (solver.limit_points) or to stop without advising
more steps."""


def limit_point(model: RigidBeadModel, err: LoadStepError, contact: str, previous: tuple) -> str:
    """The glued bead's stall named by its cause where the last converged state is stable: its tangent positive
    definite (banded Cholesky) while ever smaller increments beyond it fail, the signature of a limit point of the
    load path. Of the tangent's four lowest modes there, the one that softened most since the last target
    previous = (load, a) is named (its Rayleigh quotient there against its eigenvalue now): near a fold its
    eigenvalue falls as sqrt(F_c - F) (docs/bead_contact.md section 2f)."""
    if not err.stalled:
        return str(err)
    tangent = model.tangent(err.state, err.load)
    if TangentSolver(tangent).method != "cholesky":
        return str(err)
    values, modes = lowest_eigenpairs(tangent, k=min(4, model.n_dof - 1))
    before = model.tangent(previous[1], previous[0])
    quotients = np.einsum("ik,ik->k", modes, np.column_stack([before.matvec(m) for m in modes.T]))
    soft = int(np.argmin(values / quotients))
    cause = (" (the membrane beside the clamped edge folds, docs/bead_contact.md section 2f; tweezers.contact = "
             "'hinged' does not clamp the edge's slope)") if contact == "rigid" else ""
    return (f"{LIMIT_POINT} near {err.load:.6g} pN: smaller and smaller increments beyond it fail "
            f"from an equilibrium whose tangent is positive definite, a mode of it softening from "
            f"{quotients[soft]:.3g} at {previous[0]:g} pN to {values[soft]:.3g} pN/um{cause}; {err}")


def snap_through(model: RigidBeadModel, err: LoadStepError, target: float, options, scene: Scene) -> tuple:
    """The quasi-static jump past a limit point: beyond the fold the loading branch no longer exists, and the
    membrane at the next target load settles in a minimiser of its energy there (shell_iga.newton.minimise_energy,
    from the last converged state err.state; on p = 3, 33 x 28 from 80 pN it lands at 81.25 pN on the branch load
    control's 12.5-pN steps reach, docs/bead_contact.md section 2f). Returns (a, the results.json record, the
    minimiser's NewtonInfo)."""
    t0 = time.perf_counter()
    a, info = minimise_energy(model, err.state, target, options)
    edge = {}
    if scene.discretization.grade_toward == "contact_knot":  # edge_measures reads the bead-axis patch's edge knot
        u_e = edge_knot(scene.tweezers.contact_diameter_um, scene.geometry.radius_um)
        edge = {f"edge_min_area_ratio_{when}": round(edge_measures(model, state, u_e)["edge_min_area_ratio"], 4)
                for when, state in (("before", err.state), ("after", a))}
    return a, {"from_pN": err.load, "to_pN": target, "iterations": info.iterations,
               "energy_drop_pN_um": info.energy_history[0] - info.energy_history[-1], **edge,
               "wall_s": time.perf_counter() - t0}, info


COMPRESSED_TIP = -0.2
"""Tip area change below which a traction failure is blamed on the tip: docs/graded_knots.md measured the tip going
from -28 % to -97 % within the failing step (p = 3, 35 x 35), and 24 x 24 at [32, 64] stops with -39 % in its last
converged state (148.4 pN; docs/bead_contact.md); a healthy run has -36 % at 150 pN, but it does not fail."""


def tip_collapse(model: ShellModel, err: LoadStepError) -> str:
    """The traction contact's failure named by its cause when the tip is compressed: the membrane's area change at
    the bead tip (u = v = 1) in the last converged state, beside the load-step message."""
    surface = model.current_surface(err.state)
    (_, g_u, g_v), (_, G_u, G_v) = (s.derivatives(1.0, 1.0)[:3] for s in (surface, model.surface))
    change = np.linalg.norm(np.cross(g_u, g_v)) / np.linalg.norm(np.cross(G_u, G_v)) - 1.0
    measured = f"tip area change {change:+.0%} at {err.load:g} pN"
    if change > COMPRESSED_TIP:
        return f"{err} ({measured})"
    return (f"the membrane at the bead tip is compressed toward its collapse under the traction contact ({measured}; "
            f"tweezers.contact = 'rigid' or discretization.grading_ctrl holds the tip spans); {err}")
