"""Run outputs: results.json and history.csv rewritten after every converged step, ParaView surfaces, PNG plots.

Everything is written as a step completes (atomically, via a temporary file and rename), so a run that stops early
keeps each converged step. Only the caller's rank 0 should construct a `RunOutput`.
"""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from coupling.scene import typed
from coupling.writer import VTK_TRIANGLE, write_vtu

# The eight octants: sign flips of (x, y, z); the modelled one is (+, +, +).
OCTANT_SIGNS = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=float)


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class RunOutput:
    """The output folder of one run: results.json, history.csv, surfaces/, PNG plots.

    `results["rest"]` is the unloaded state (step 0), `results["steps"]` the converged load steps; history.csv has
    one row for each, every column a per-step value (run totals are in results.json). A resumed run keeps the
    stored scene and records any setting it was allowed to change (coupling.run_folder.SAFE_ON_RESUME) under
    `resumed_with`. `RunOutput.active` is the last one constructed in this process: the run in progress, whose stop
    coupling.stops records.
    """

    active: "RunOutput | None" = None
    lock = threading.RLock()  # flush, from the main thread or coupling.stops' recording thread

    def __init__(self, folder: str | Path, scene, resume: bool = False, resumed_with: dict | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.t0 = self.t_process = time.perf_counter()
        path = self.folder / "results.json"
        if resume and path.exists():
            self.results = json.loads(path.read_text())
            self.t0 -= self.results.get("wall_s", 0.0)
            self.results.pop("stopped", None)
            self.results.pop("remaining_steps", None)  # a run in progress has none (Results.complete)
            if resumed_with:
                self.results["resumed_with"] = {**self.results.get("resumed_with", {}), **resumed_with}
        else:
            # results.json records the scene as resolved: the dict a Scene was made from (what --resume compares)
            self.results = {"scene": typed(scene).resolved, "steps": [], "wall_s": 0.0}
        RunOutput.active = self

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
        with self.lock:
            self.results["wall_s"] = self.elapsed()
            write_atomic(self.folder / "results.json", json.dumps(_plain(self.results), indent=1))
            rows = self.rows()
            if rows:
                keys = list(dict.fromkeys(k for r in rows for k in r if not isinstance(r[k], (dict, list))))
                write_csv(self.folder / "history.csv", keys, rows, other_keys="ignore")  # the lists stay in JSON

    def finish(self, total_steps: int, tag: str, verbose: bool) -> None:
        """Record how many load steps remain (0 for a finished run) and say so: stopping early is not finishing."""
        remaining = total_steps - len(self.steps)
        self.set("remaining_steps", remaining)
        if remaining:
            print(f"[{tag}] stopped after step {len(self.steps)} of {total_steps} as asked: {remaining} steps remain "
                  f"(continue with --resume {self.folder}); {self.elapsed():.1f} s", flush=True)
        elif verbose:
            this = time.perf_counter() - self.t_process
            earlier = (f" ({self.elapsed():.2f} s with the earlier sessions of this run)"
                       if self.t0 != self.t_process else "")
            print(f"[{tag}] done in {this:.2f} s{earlier} -> {self.folder}", flush=True)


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


def write_table(folder: Path, stem: str, data: dict, rows: list[dict], columns) -> None:
    """A table of runs (study, spectrum) as <stem>.json (data, NaN written as null) and <stem>.csv (rows over
    columns), each atomically: a sweep rewrites both after every run, and a reader never sees half a file."""
    write_atomic(folder / f"{stem}.json", json.dumps(json_safe(data), indent=1))
    write_csv(folder / f"{stem}.csv", columns, rows)


def write_csv(path: Path, columns, rows: list[dict], other_keys: str = "raise") -> None:
    """rows (dicts) over columns, "" where a row lacks one, written atomically; a key outside columns is an error
    unless other_keys = "ignore"."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, restval="", extrasaction=other_keys)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def json_safe(obj):
    """NaN and inf are not JSON: write null."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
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
    """A triangle surface with point data as VTU, byte for byte what meshio writes (binary, uncompressed: zlib took
    longer than a load step of the shell) less its comment line. Written here because importing meshio was 0.15-0.26
    s of the tweezers scene's start (measured), while both writers take about 5 ms a file."""
    write_vtu(path, points, triangles, VTK_TRIANGLE, point_data)


def write_pvd(path: Path, entries: list[tuple[float, str]]) -> None:
    """ParaView collection of a time series of files (time = load value)."""
    lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "<Collection>"]
    lines += [f'<DataSet timestep="{t:.9g}" part="0" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>"]
    write_atomic(path, "\n".join(lines) + "\n")


class DiametersPlotter:
    """plot_diameters in a child process started before the solve: the child imports matplotlib (0.7-0.85 s, the
    largest single share of the tweezers scene's 3.7-4.8 s process wall, measured) while the run solves, and the run
    waits at its end only for the drawing. The PNG is the one plot_diameters draws in-process."""

    def __init__(self):
        # this package's own copy, whatever the working directory and the installed one
        path = os.pathsep.join([str(Path(__file__).resolve().parent.parent), os.environ.get("PYTHONPATH", "")])
        self._child = subprocess.Popen([sys.executable, "-m", "coupling.plot_child"], stdin=subprocess.PIPE,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                       env={**os.environ, "PYTHONPATH": path})

    def plot(self, path: Path, steps: list[dict], load_label: str, **options) -> None:
        """plot_diameters(path, steps, load_label, **options) in the child; its error, if any, raised here."""
        request = json.dumps(_plain({"path": str(path), "steps": steps, "load_label": load_label, **options}))
        _, err = self._child.communicate(request)
        if self._child.returncode:
            lines = err.strip().splitlines() or [f"exit code {self._child.returncode}"]
            raise RuntimeError(f"{path.name}: the plotting process failed: {lines[-1]}")


def plot_diameters(path: Path, steps: list[dict], load_label: str, extra: tuple[str, str] | None = None,
                   reference: dict | None = None, measured: dict | None = None,
                   extra_reference: dict | None = None) -> None:
    """Axial, transverse and polar diameters (and optionally one more quantity on a second axis) against load,
    with measured diameters (coupling.measured columns) as points with their error bars when given. `reference`
    {label: (loads, diameters)} is drawn as black stars on the diameters' axis, `extra_reference` {label: (loads,
    values)} as red diamonds on the second axis, so that a paper's force is not read off a diameter's star."""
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
        for ref_label, (x, y) in (extra_reference or {}).items():
            h += ax2.plot(x, y, "D", mfc="none", mec="tab:red", mew=1.5, ms=9, label=ref_label)
        # headroom: with autoscaling both curves end at the top right, and the force's end sat on the paper's
        # axial star; the force axis from 0 to 1.6 times its largest value ends the force curve lower
        values = [s[key] for s in steps] + [v for _, ys in (extra_reference or {}).values() for v in ys]
        top = max([abs(v) for v in values if np.isfinite(v)] or [1.0])
        ax2.set_ylim(min(0.0, min(values)), 1.6 * top)
        ax2.set_ylabel(label)
        handles += h
        labels += [line.get_label() for line in h]
    ax.legend(handles, labels, loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
