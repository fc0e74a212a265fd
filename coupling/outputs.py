"""Run outputs: results.json and history.csv rewritten after every converged step, ParaView surfaces, PNG plots.

Everything is written as a step completes (atomically, via a temporary file and rename), so a run that stops early
keeps each converged step. Only the caller's rank 0 should construct a `RunOutput`.
"""
from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import numpy as np

# The eight octants: sign flips of (x, y, z); the modelled one is (+, +, +).
OCTANT_SIGNS = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class RunOutput:
    """The output folder of one run: results.json, history.csv, surfaces/, PNG plots.

    `results["rest"]` is the unloaded state (step 0), `results["steps"]` the converged load steps; history.csv has
    one row for each, every column a per-step value (run totals are in results.json). A resumed run keeps the
    stored scene and records any setting it was allowed to change (coupling.run_folder.SAFE_ON_RESUME) under
    `resumed_with`.
    """

    def __init__(self, folder: str | Path, scene: dict, resume: bool = False, resumed_with: dict | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.t0 = time.perf_counter()
        path = self.folder / "results.json"
        if resume and path.exists():
            self.results = json.loads(path.read_text())
            self.t0 -= self.results.get("wall_s", 0.0)
            self.results.pop("stopped", None)
            if resumed_with:
                self.results["resumed_with"] = {**self.results.get("resumed_with", {}), **resumed_with}
        else:
            self.results = {"scene": scene, "steps": [], "wall_s": 0.0}

    @property
    def steps(self) -> list[dict]:
        return self.results["steps"]

    def rows(self) -> list[dict]:
        """The rest state (when the run has one) and every converged step: what history.csv and the plots show."""
        return ([self.results["rest"]] if "rest" in self.results else []) + self.steps

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def set(self, key: str, value) -> None:
        self.results[key] = value
        self.flush()

    def add_step(self, step: dict) -> None:
        self.steps.append(step)
        self.flush()

    def flush(self) -> None:
        self.results["wall_s"] = self.elapsed()
        _write_atomic(self.folder / "results.json", json.dumps(_plain(self.results), indent=1))
        rows = self.rows()
        if rows:
            keys = list(dict.fromkeys(k for r in rows for k in r if not isinstance(r[k], (dict, list))))
            tmp = self.folder / "history.csv.tmp"
            with tmp.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(keys)
                w.writerows([[r.get(k, "") for k in keys] for r in rows])
            os.replace(tmp, self.folder / "history.csv")

    def finish(self, total_steps: int, tag: str, verbose: bool) -> None:
        """Record how many load steps remain (0 for a finished run) and say so: stopping early is not finishing."""
        remaining = total_steps - len(self.steps)
        self.set("remaining_steps", remaining)
        if remaining:
            print(f"[{tag}] stopped after step {len(self.steps)} of {total_steps} as asked: {remaining} steps remain "
                  f"(continue with --resume {self.folder}); {self.elapsed():.1f} s", flush=True)
        elif verbose:
            print(f"[{tag}] done in {self.elapsed():.2f} s -> {self.folder}", flush=True)


def _plain(obj):
    """JSON-safe copy (numpy scalars and arrays to Python)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def mirrored_cell_surface(points: np.ndarray, point_data: dict[str, np.ndarray] | None = None,
                          odd_in_z: tuple[str, ...] = ()):
    """The whole cell from an octant sampled on a (m, n) parameter grid: 8 mirrored copies as triangles.

    `points` is (m, n, 3); vector point data (m, n, 3) is mirrored with the points, scalar data copied, except the
    scalars named in `odd_in_z`, which change sign with z (the membrane jump: the potential about V/2 is odd in z).
    Triangles of an odd number of reflections are flipped so that all normals point outward.
    """
    m, n, _ = points.shape
    ii, jj = np.meshgrid(np.arange(m - 1), np.arange(n - 1), indexing="ij")
    a = (ii * n + jj).ravel()
    tri = np.concatenate([np.stack([a, a + n, a + n + 1], 1), np.stack([a, a + n + 1, a + 1], 1)])
    flat = points.reshape(-1, 3)
    all_points, all_tri, data = [], [], {k: [] for k in (point_data or {})}
    for k, s in enumerate(OCTANT_SIGNS):
        all_points.append(flat * s)
        t = tri if np.prod(s) > 0 else tri[:, ::-1]
        all_tri.append(t + k * flat.shape[0])
        for name, values in (point_data or {}).items():
            v = values.reshape(flat.shape[0], -1)
            data[name].append(v * s if v.shape[1] == 3 else v * s[2] if name in odd_in_z else v)
    pts = np.concatenate(all_points)
    cells = np.concatenate(all_tri)
    return pts, cells, {k: np.concatenate(v) for k, v in data.items()}


def write_surface_vtu(path: Path, points: np.ndarray, triangles: np.ndarray, point_data: dict) -> None:
    import meshio  # pure-Python writer; imports neither gmsh nor dolfinx

    # Uncompressed binary: zlib took longer than a load step of the shell.
    meshio.write(str(path), meshio.Mesh(points, [("triangle", triangles)], point_data=point_data),
                 file_format="vtu", binary=True, compression=None)


def write_pvd(path: Path, entries: list[tuple[float, str]]) -> None:
    """ParaView collection of a time series of files (time = load value)."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "<Collection>"]
    lines += [f'<DataSet timestep="{t:.9g}" part="0" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>"]
    _write_atomic(path, "\n".join(lines) + "\n")


def plot_diameters(path: Path, steps: list[dict], load_label: str, extra: tuple[str, str] | None = None,
                   reference: dict | None = None, measured: dict | None = None) -> None:
    """Axial, transverse and polar diameters (and optionally one more quantity on a second axis) against load,
    with measured diameters (coupling.measured columns) as points with their error bars when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    load = [s["load"] for s in steps]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for key, label, style in (("axial_um", "axial", "o-"), ("transverse_um", "transverse", "s-"),
                              ("polar_um", "polar", "^-")):
        ax.plot(load, [s[key] for s in steps], style, ms=3, label=label)
    if reference:
        for label, (x, y) in reference.items():
            ax.plot(x, y, "k*", ms=9, label=label)
    for key, color in (("axial_um", "C0"), ("transverse_um", "C1")):
        if measured and key in measured:
            ax.errorbar(measured["load"], measured[key], yerr=measured.get(key.replace("_um", "_sd_um")), fmt="x",
                        color=color, ms=6, capsize=2, label=f"measured {key.split('_')[0]}")
    ax.set_xlabel(load_label)
    ax.set_ylabel("diameter [µm]")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if extra:
        key, label = extra
        ax2 = ax.twinx()
        h = ax2.plot(load, [s[key] for s in steps], "d--", color="tab:red", ms=3, label=label)
        ax2.set_ylabel(label)
        handles += h
        labels += [label]
    ax.legend(handles, labels, loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
