"""The output folder a run may write into: a new or empty one, an earlier run's cleared on request (--overwrite),
or a stopped run's own, which --resume continues without changing the problem.

Every refusal is a SceneError (one line naming the folder or the key, exit 2): nothing is written before it.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from coupling.scene import SceneError, load_scene, resolve

# Keys a resume may change: limits on iterations and cuts decide whether a step converges, not the state it
# converges to (each step is still solved to solver.tolerance / coupling.tolerance, which may not change).
# solver.limit_points decides what follows a stop at a limit point, not the converged steps before it. The output
# keys change what is drawn, not what is solved.
SAFE_ON_RESUME = {("scene", "description"), ("solver", "max_iterations"), ("solver", "max_cuts"),
                  ("solver", "limit_points"),
                  ("coupling", "max_iterations"), ("output", "surface_samples_per_element"),
                  ("output", "measured_csv")}


def prepare_new(folder: Path, overwrite: bool) -> None:
    """Refuse a folder that already holds files, unless overwrite is asked and it holds a run's output."""
    if folder.exists() and not folder.is_dir():
        raise SceneError(f"--out = {str(folder)!r}: is a file, not a folder")
    if not folder.exists() or not any(folder.iterdir()):
        writable(folder)
        return
    if not (folder / "results.json").exists():
        raise SceneError(f"--out = {str(folder)!r}: holds files that are not a run's output; choose another folder")
    if not overwrite:
        raise SceneError(f"--out = {str(folder)!r}: holds an earlier run; give --overwrite to clear it first, "
                         "or --resume to continue it")
    shutil.rmtree(folder)


def writable(folder: Path) -> None:
    """Create folder (and its parents) and write a file in it, or refuse it by name (/proc/x, /dev/null/x, a
    read-only disk) before anything is computed."""
    probe = folder / ".write_probe"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise SceneError(f"--out = {str(folder)!r}: cannot write there ({err.strerror})") from None


def stored_results(folder: Path) -> dict:
    path = folder / "results.json"
    if not path.exists():
        raise SceneError(f"--resume = {str(folder)!r}: no results.json in that folder")
    return json.loads(path.read_text())


def resume_scene(folder: Path, scene_file: str | None, overrides: list[str]) -> tuple[dict, dict]:
    """The stored scene with the safe overrides applied, and those changes as {"section.key": value}.

    A scene file given with --resume must describe the stored problem; so must every override (SAFE_ON_RESUME
    apart)."""
    stored = stored_results(folder)["scene"]
    scene = load_scene(scene_file, overrides) if scene_file else resolve(stored, overrides)
    changed = {}
    for section in sorted(set(stored) | set(scene)):
        old, new = stored.get(section, {}), scene.get(section, {})
        for key in sorted(set(old) | set(new)):
            if old.get(key) == new.get(key):
                continue
            if (section, key) not in SAFE_ON_RESUME:
                raise SceneError(f"{section}.{key} = {new.get(key)!r}: the run in {str(folder)!r} has "
                                 f"{old.get(key)!r}; a resume cannot change the problem (start a new run)")
            changed[f"{section}.{key}"] = new.get(key)
    return scene, changed


def check_state(folder: Path) -> None:
    """state.npz must be the state of results.json's last step (or absent with no step)."""
    results = stored_results(folder)
    steps = results.get("steps", [])
    if results.get("mechanics", {}).get("n_dof") == 0:
        return  # a field-only run has no shell state: its load levels are independent
    path = folder / "state.npz"
    if not path.exists():
        if steps:
            raise SceneError(f"--resume = {str(folder)!r}: results.json has {len(steps)} steps but there is no "
                             "state.npz")
        return
    with np.load(path) as state:
        step, load, n = int(state["step"]), float(state["load"]), state["a"].shape[0]
    last = steps[-1] if steps else {"step": 0, "load": 0.0}
    if (step, load) != (last["step"], last["load"]):
        raise SceneError(f"--resume = {str(folder)!r}: state.npz is step {step} at load {load:g}, results.json's "
                         f"last step is {last['step']} at load {last['load']:g}")
    n_dof = results.get("mechanics", {}).get("n_dof")
    if n_dof is not None and n != n_dof:
        raise SceneError(f"--resume = {str(folder)!r}: state.npz has {n} unknowns, results.json's shell {n_dof}")
