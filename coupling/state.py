"""The run folder's state.npz: the last converged state and the arrays a resumed run needs beside it."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from coupling.errors import RunFailed


def save_state(folder: Path, step: int, load: float, a: np.ndarray, **arrays) -> None:
    """The last converged state (and any arrays a resumed run needs besides it), replaced atomically."""
    tmp = folder / "state.tmp.npz"
    np.savez(tmp, step=step, load=load, a=a, **arrays)
    tmp.replace(folder / "state.npz")


def load_state(folder: Path, n_dof: int):
    path = folder / "state.npz"
    if not path.exists():
        return 0, 0.0, np.zeros(n_dof)
    data = np.load(path)
    if data["a"].shape != (n_dof,):
        raise RunFailed(f"--resume: state.npz has {data['a'].shape[0]} unknowns, the scene {n_dof}")
    return int(data["step"]), float(data["load"]), data["a"]


def saved_array(folder: Path, name: str) -> np.ndarray | None:
    """An array that save_state stored beside the state, or None."""
    return saved_arrays(folder, (name,)).get(name)


def saved_arrays(folder: Path, names) -> dict:
    """Those of the named arrays that save_state stored beside the state."""
    path = folder / "state.npz"
    if not path.exists():
        return {}
    with np.load(path) as data:
        return {name: data[name] for name in names if name in data.files}
