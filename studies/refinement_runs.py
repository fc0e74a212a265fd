"""One run of a refinement study: a scene plus overrides, timed, reduced to one table row (failures included).

Mechanics runs go in-process (`coupling.mechanics.run_tweezers`); coupled runs go to `mpirun -n 2 python -m
coupling.run` in a subprocess, whose results.json is read back. Wall time is `time.perf_counter`, CPU time
`time.process_time` in-process and the children's rusage for MPI (the sum over both ranks).
"""
from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from coupling import api
from coupling.errors import RunFailed
from coupling.scene import SceneError, effects

SCENES = api.ROOT / "scenes"
COLUMNS = ("study", "label", "status", "message", "degree", "ctrl_per_dir", "grading_ratio", "n_ctrl", "shell_n_dof",
           "element", "membrane_size_um", "field_n_dof", "field_n_cells", "parameter_set", "target_load", "load",
           "axial_um", "transverse_um", "polar_um", "force_z_half_pN", "steps_done", "wall_s", "cpu_s", "shell_s",
           "field_s", "mesh_s", "solve_s", "traction_s", "load_avg", "folder",
           # the field study's (studies.refinement_field): which scene and method, the path's degree, elements per
           # direction (IGA) or 1 / h (FEM), the errors and what they are measured against
           "scene", "method", "field_degree", "refinement", "jump_error", "traction_error", "force_error",
           "reference")
NAN = float("nan")


@dataclass(frozen=True)
class RunSpec:
    """A scene file and its `--set` overrides; `label` names the run's folder and its table row."""

    study: str
    label: str
    scene: str
    overrides: tuple[str, ...] = field(default_factory=tuple)


def final_load(scene: dict) -> float:
    return scene["electric"]["voltage_V"] if "electric" in effects(scene) else scene["tweezers"]["force_pN"]


def table_row(spec: RunSpec, scene: dict, results: dict | None, wall: float, cpu: float, folder: Path,
              message: str = "") -> dict:
    """The row of one run; a run that did not reach its final load is `failed` with the reason."""
    d, target = scene["discretization"], final_load(scene)
    results = results or {}
    steps = results.get("steps", [])
    last = steps[-1] if steps else {}
    mech, fld = results.get("mechanics", {}), results.get("field", {})
    m = scene.get("field_mesh", {})
    timings = results.get("timings", {})  # the run's totals (a step's record holds that step's share)
    coupled = "electric" in effects(scene)
    done = bool(steps) and math.isclose(last["load"], target, rel_tol=1e-9)
    if not message and not done:
        message = f"stopped at load {last.get('load', 0.0):g} of {target:g}"
    field_s = sum(timings.get(k, NAN) for k in ("mesh_s", "solve_s", "traction_s")) if coupled else 0.0
    fem = d["method"] == "fem"  # the triangle shell: linear, its nodes in n_ctrl (Fig. 4's N), n in refinement
    row = {"study": spec.study, "label": spec.label, "status": "ok" if done and not message else "failed",
           "message": message, "degree": 1 if fem else d["degree"], "ctrl_per_dir": NAN if fem else d["ctrl_per_dir"],
           "grading_ratio": d["fem_tip_grading"] if fem else d["grading_ratio"],
           "n_ctrl": mech.get("n_nodes", NAN) if fem else mech.get("n_ctrl", d["ctrl_per_dir"] ** 2),
           "shell_n_dof": mech.get("n_dof", NAN),
           "element": m.get("element", ""), "membrane_size_um": m.get("membrane_size_um", NAN),
           "field_n_dof": fld.get("n_dof", NAN), "field_n_cells": fld.get("n_cells", NAN),
           "parameter_set": scene.get("material", {}).get("parameter_set", ""), "target_load": target,
           "load": last.get("load", NAN), "steps_done": len(steps), "wall_s": wall, "cpu_s": cpu,
           "shell_s": timings.get("shell_s", NAN) if coupled else wall, "field_s": field_s,
           "mesh_s": timings.get("mesh_s", NAN) if coupled else 0.0,
           "solve_s": timings.get("solve_s", NAN) if coupled else 0.0,
           "traction_s": timings.get("traction_s", NAN) if coupled else 0.0,
           # the machine's 1-minute load average as the run ended: a wall time taken beside other jobs (load above
           # the core count) says so in its own row
           "load_avg": os.getloadavg()[0], "folder": str(folder)}
    if fem:
        row.update(method="fem", refinement=d["fem_elements_per_edge"])
    for key in ("axial_um", "transverse_um", "polar_um", "force_z_half_pN"):
        row[key] = last.get(key, NAN) if row["status"] == "ok" else NAN
    return row


def _read_results(folder: Path) -> dict | None:
    path = folder / "results.json"
    return json.loads(path.read_text()) if path.exists() else None


def run_mechanics(spec: RunSpec, folder: Path) -> dict:
    """A tweezers run in this process; a failed run (RunFailed, SceneError) becomes a failed row."""
    scene = api.load_scene(SCENES / spec.scene, spec.overrides)
    wall0, cpu0, message = time.perf_counter(), time.process_time(), ""
    try:
        api.run(scene, folder, overwrite=True)  # a rerun row starts from an empty folder
    except (RunFailed, SceneError) as err:  # the model's failures (LoadStepError -> RunFailed, a refused row): the
        # study goes on; a programming error is raised
        message = f"{type(err).__name__}: {err}".splitlines()[0]
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return table_row(spec, scene, _read_results(folder), wall, cpu, folder, message)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_coupled(spec: RunSpec, folder: Path, ranks: int = 2, timeout_s: float | None = None) -> dict:
    """A coupled run under `mpirun -n ranks` in a subprocess; non-zero exit or timeout becomes a failed row."""
    scene = api.load_scene(SCENES / spec.scene, spec.overrides)
    wall0, cpu0, message, timed_out = time.perf_counter(), _children_cpu(), "", False
    try:
        message = api.launch_failure(api.launch(SCENES / spec.scene, folder, spec.overrides, ranks=ranks,
                                                timeout_s=timeout_s))
    except subprocess.TimeoutExpired:
        message, timed_out = f"timeout after {timeout_s:g} s", True
    wall = time.perf_counter() - wall0
    # the killed ranks are never reaped by mpirun, so their CPU time is not in the rusage
    cpu = math.nan if timed_out else _children_cpu() - cpu0
    return table_row(spec, scene, _read_results(folder), wall, cpu, folder, message)
