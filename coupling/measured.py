"""Measured diameters to set beside a run's own (scene key `output.measured_csv`), read and checked.

The CSV has a header row with `load` (the scene's unit: pN for tweezers, V for electric scenes) and `axial_um`, and
optionally `transverse_um`, `axial_sd_um`, `transverse_sd_um` (standard deviations, drawn as error bars); lines
starting with `#` are comments. Any other problem (a missing column, a value that is not a finite number, a negative
load, fewer than one row) is a SceneError naming the key and the file.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from coupling.errors import SceneError

REQUIRED = ("load", "axial_um")
OPTIONAL = ("transverse_um", "axial_sd_um", "transverse_sd_um")


def read_measured_csv(path: str | Path, key: str = "output.measured_csv") -> dict[str, list[float]]:
    """Columns of the file as lists of floats (the required ones and whichever optional ones it has); errors name
    `key`, the option that gave the file (the scene key, or the fit's --data)."""
    where = f"{key} = {str(path)!r}"
    try:
        lines = [line for line in Path(path).read_text().splitlines() if line.strip() and not line.startswith("#")]
    except OSError as err:
        raise SceneError(f"{where}: cannot be read ({err.strerror})") from None
    rows = list(csv.DictReader(lines))
    if not rows:
        raise SceneError(f"{where}: no data rows")
    missing = [c for c in REQUIRED if c not in rows[0]]
    if missing:
        raise SceneError(f"{where}: missing column(s) {', '.join(missing)}")
    columns = {}
    for name in REQUIRED + tuple(c for c in OPTIONAL if c in rows[0]):
        values = []
        for k, row in enumerate(rows, start=1):
            try:
                value = float(row[name])
            except (TypeError, ValueError):
                value = math.nan
            if not math.isfinite(value):
                raise SceneError(f"{where}: row {k}, {name} = {row[name]!r} is not a finite number")
            values.append(value)
        columns[name] = values
    if min(columns["load"]) < 0:
        raise SceneError(f"{where}: negative load {min(columns['load']):g}")
    return columns


def measured_diameters(scene) -> dict | None:
    """The typed scene's measured diameters for diameters.png (output.measured_csv), or None."""
    path = scene.output.measured_csv
    return read_measured_csv(path) if path else None
