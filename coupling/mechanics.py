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
from coupling.state import load_state, save_state
from coupling.surfaces import SurfaceWriter, write_rest
from shell_iga.model import tweezers_model
from shell_iga.newton import LoadStepError, follow_load_path

PAPER_AXIAL_200PN = 15.894  # um, Sec. 5.1 converged k-refinement value


def iga_tweezers_setup(scene: dict) -> tuple:
    """The IGA shell of a tweezers scene: (model, results.json "mechanics", the surface writer of a RunOutput, the
    resolution for the log line)."""
    surface, fit_error = membrane_patch(scene)
    model = tweezers_model(surface, parameter_set(scene["material"]), energy_terms(scene),
                           contact_diameter_um=scene["tweezers"]["contact_diameter_um"])
    return (model, mechanics_info(scene, model, fit_error),
            lambda output: SurfaceWriter(output, surface, scene["output"]["surface_samples_per_element"], model),
            f"p={scene['discretization']['degree']} n={surface.shape[0]}x{surface.shape[1]}")


def run_tweezers(scene: dict, out: Path, resume: bool = False, verbose: bool = True,
                 stop_after: int | None = None, resumed_with: dict | None = None,
                 setup=iga_tweezers_setup) -> RunOutput:
    """16 load steps of the bead force to F (Sec. 5.1); each converged step is written as it completes. setup(scene)
    builds the shell (iga_tweezers_setup; coupling.mechanics_fem for discretization.method = "fem")."""
    t_start = time.perf_counter()
    tw = scene["tweezers"]
    model, info, surface_writer, resolution = setup(scene)
    output = RunOutput(out, scene, resume=resume, resumed_with=resumed_with)
    output.results["mechanics"] = info
    surfaces = surface_writer(output)
    write_rest(output, surfaces, model, newton_iterations=0)
    output.flush()
    first, load0, a0 = load_state(output.folder, model.n_dof) if resume else (0, 0.0, np.zeros(model.n_dof))
    loads = np.linspace(0.0, tw["force_pN"], tw["steps"] + 1)[first + 1:(stop_after or tw["steps"]) + 1]
    options, max_cuts = newton_options(scene)
    clock = {"t": time.perf_counter(), "step": first}
    if verbose:
        print(f"[tweezers] {resolution} dofs={model.n_dof} terms={','.join(energy_terms(scene))} "
              f"set={scene['material']['parameter_set']} setup {time.perf_counter() - t_start:.2f} s", flush=True)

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
