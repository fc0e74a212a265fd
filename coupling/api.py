"""The Python entry point beside the CLI: load a scene, run it, read its results as objects.

    from coupling import api
    scene = api.load_scene("scenes/optical_tweezers.toml", ["tweezers.force_pN=100"])
    res = api.run(scene, "results/tw100", overwrite=True)
    res.final["axial_um"], res.column("axial_um")        # the last step; rest state + every step

`coupling.run` (the CLI), the study, the spectrum and the fit are built on these functions. `run` works in this
process on one rank (a coupled scene then solves its field serially); `launch` runs a scene file under
`mpirun -n RANKS python -m coupling.run`, as the CLI would, and returns the same Results.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.outputs import RunOutput
from coupling.run_folder import prepare_new
from coupling.scene import Scene, SceneError, resolve, typed
from coupling.scene import load_scene as _load_scene_file
from coupling.stops import record_stop

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "electrodeformation.toml"
# OpenMPI refuses root without the first two; the third lets 2 ranks share fewer cores (CI machines); the fourth
# keeps mpirun's banner from following a rank's one-line error (the exit code stays; as the Makefile).
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMPI_MCA_rmaps_base_oversubscribe": "1", "OMPI_MCA_orte_execute_quiet": "1", "OPENBLAS_NUM_THREADS": "1"}


# load_scene and scene_from_dict return the resolved dict, not a Scene: the dict is the scene a user or a study edits
# (studies.fit and studies.spectrum set keys on a copy for each run) and what results.json records; run() types it.
def load_scene(path: str | Path | None = None, overrides=()) -> dict:
    """The resolved scene (every key its effects and method read, with its default) of a TOML file and overrides;
    coupling.scene.Scene.of(scene) is its typed view."""
    return _load_scene_file(path or DEFAULT_SCENE, list(overrides))


def scene_from_dict(raw: dict, overrides=()) -> dict:
    """The resolved scene of a dict shaped like a scene file (a notebook's alternative to a TOML file)."""
    return resolve(raw, list(overrides))


def runner(scene: Scene | dict):
    """The function that runs this scene's effects, called with the Scene: the electric runs (field-only or coupled)
    or the tweezers."""
    s = typed(scene)
    fx = s.effects
    if "electric" in fx:
        from coupling.scheme import run_electric

        return run_electric
    if "tweezers" in fx and s.discretization.method == "fem":
        from coupling.mechanics_fem import run_tweezers_fem

        return run_tweezers_fem
    if "tweezers" in fx:
        from coupling.mechanics import run_tweezers

        return run_tweezers
    raise SceneError(f"scene.effects = {sorted(fx)}: no load (add tweezers or electric)")


@dataclass(frozen=True)
class Results:
    """A run's results.json as read from its folder: `data` holds it all, the properties name its parts."""

    folder: Path
    data: dict

    @classmethod
    def load(cls, folder: str | Path) -> "Results":
        path = Path(folder) / "results.json"
        if not path.exists():
            raise FileNotFoundError(f"{path}: no results.json (not a run folder, or the run failed before its "
                                    "first write)")
        return cls(Path(folder), json.loads(path.read_text()))

    @property
    def scene(self) -> dict:
        """The resolved scene as results.json records it (Scene.of(res.scene) types it)."""
        return self.data["scene"]

    @property
    def steps(self) -> list[dict]:
        return self.data["steps"]

    @property
    def rows(self) -> list[dict]:
        """The rest state (load 0) when the run has one, then every converged step: history.csv's rows."""
        return ([self.data["rest"]] if "rest" in self.data else []) + self.steps

    @property
    def final(self) -> dict:
        """The last converged step (empty if none converged)."""
        return self.steps[-1] if self.steps else {}

    @property
    def complete(self) -> bool:
        """Every load step converged: no `stopped` record and none remaining. A run writes `remaining_steps` only
        when it ends, so a run that was killed (no such record) is not complete."""
        return bool(self.steps) and "stopped" not in self.data and self.data.get("remaining_steps") == 0

    @property
    def stopped(self) -> str | None:
        return self.data.get("stopped")

    def column(self, key: str) -> np.ndarray:
        """One quantity over the rows (rest state first); NaN where a row lacks it."""
        return np.array([float(r.get(key, np.nan)) for r in self.rows])


def run(scene: Scene | dict, out: str | Path, *, overwrite: bool = False, resume: bool = False, verbose: bool = False,
        stop_after: int | None = None) -> Results:
    """Run a resolved scene into `out` in this process, as `coupling.run` does on one rank.

    Raises SceneError for a folder that may not be written (as the CLI's exit 2) and coupling.errors.RunFailed
    when a load step cannot be reached (exit 1); the converged steps are in `out` either way."""
    out, scene = Path(out), typed(scene)
    go = runner(scene)
    if resume:
        if overwrite:
            raise SceneError("overwrite with resume: a resume continues its folder, it cannot clear it")
    else:
        prepare_new(out, overwrite)
    try:
        go(scene, out, resume=resume, verbose=verbose, stop_after=stop_after)
    except RunFailed:
        record_stop(scene, out)
        raise
    except KeyboardInterrupt:
        done = len(RunOutput.active.steps) if RunOutput.active is not None else 0
        record_stop(scene, out, f"interrupted (KeyboardInterrupt) after step {done}")
        raise
    return Results.load(out)


def launch(scene_file: str | Path, out: str | Path, overrides=(), *, ranks: int = 2, overwrite: bool = True,
           timeout_s: float | None = None, quiet: bool = True,
           checkout: Path | None = None) -> subprocess.CompletedProcess:
    """`mpirun -n ranks python -m coupling.run scene_file --set ... --out out` in a subprocess of its own session
    (so a timeout ends mpirun and every rank together); ranks = 1 runs the CLI without mpirun (no MPI start-up in a
    timed run). Returns the finished process (returncode, stderr); read its results with Results.load(out).
    checkout: another clone whose code runs (its .venv's python, from its folder), for benchmarks pairing two
    versions. Raises subprocess.TimeoutExpired after ending the run on a timeout."""
    import signal

    python = sys.executable if checkout is None else str(Path(checkout) / ".venv" / "bin" / "python")
    command = [python, "-m", "coupling.run", str(scene_file),
               *[arg for o in overrides for arg in ("--set", o)], "--out", str(out)]
    command = (["mpirun", "-n", str(ranks)] if ranks > 1 else []) + command
    command += ["--overwrite"] if overwrite else []
    command += ["--quiet"] if quiet else []
    proc = subprocess.Popen(command, cwd=checkout or ROOT, env={**os.environ, **MPI_ENV}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(command, proc.returncode, "", stderr)


def launch_failure(proc: subprocess.CompletedProcess) -> str:
    """Why a launched run failed, in one line: coupling.run's own "error: ..." (mpirun appends its abort banner
    after it), else the last line of stderr that is not the banner's; "" for a run that succeeded."""
    if proc.returncode == 0:
        return ""
    lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")] or \
        [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("---")]
    return f"exit {proc.returncode}: {lines[-1] if lines else 'no message'}"
