"""The measured curve a fit takes (coupling.measured's CSV, checked for fitting), read and written in that format."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coupling.measured import read_measured_csv
from coupling.scene import SceneError

DIAMETERS = ("axial_um", "transverse_um")


@dataclass(frozen=True)
class MeasuredCurve:
    """Diameters against load; `sd` holds the SD of every fitted column, or is None for an unweighted fit."""

    load: np.ndarray
    values: dict  # column -> (n,) array, the fitted diameters (axial_um and, if given, transverse_um)
    sd: dict | None  # column -> (n,) array
    source: str

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(self.values)

    @property
    def stacked(self) -> np.ndarray:
        """Every fitted value, column after column: the order of the fit's residuals."""
        return np.concatenate([self.values[c] for c in self.columns])

    @property
    def weights(self) -> np.ndarray:
        """1/SD per stacked value (ones when no SDs were given)."""
        if self.sd is None:
            return np.ones(self.stacked.size)
        return 1.0 / np.concatenate([self.sd[c] for c in self.columns])


def read_curve(path: str | Path, columns=None) -> MeasuredCurve:
    """The --data file as a MeasuredCurve of the diameters named in `columns` (default: every one it has); bad data
    is a SceneError naming `--data`, the file and the problem.

    On top of coupling.measured's checks: at least two rows (one point leaves no residual to estimate the
    interval from), positive SDs (a zero SD is an infinite weight), no SD column without its diameter, and either
    an SD for every fitted diameter or none (a partly weighted residual mixes um with multiples of the SD)."""
    where = f"--data = {str(path)!r}"
    raw = read_measured_csv(path, key="--data")
    n = len(raw["load"])
    if n < 2:
        raise SceneError(f"{where}: a single point; a fit needs at least two")
    if max(raw["load"]) <= 0:
        raise SceneError(f"{where}: every load is 0; the unloaded cell says nothing of the network's stiffness")
    for c in columns or ():
        if c not in DIAMETERS or c not in raw:
            raise SceneError(f"--columns: {c!r} is not a diameter column of {where} (it has "
                             f"{', '.join(d for d in DIAMETERS if d in raw)})")
    values = {c: np.array(raw[c]) for c in DIAMETERS if c in raw and (not columns or c in columns)}
    unchosen = {d.replace("_um", "_sd_um") for d in DIAMETERS if d in raw and d not in values}
    raw = {c: v for c, v in raw.items() if c not in unchosen}  # the SDs of diameters left out of the fit
    sd_columns = [c for c in raw if c.endswith("_sd_um")]
    for c in sd_columns:
        if c.replace("_sd_um", "_um") not in values:
            raise SceneError(f"{where}: column {c} without {c.replace('_sd_um', '_um')}")
        if min(raw[c]) <= 0:
            raise SceneError(f"{where}: {c} = {min(raw[c]):g}: an SD must be > 0")
    if sd_columns and len(sd_columns) != len(values):
        missing = [c.replace("_um", "_sd_um") for c in values if c.replace("_um", "_sd_um") not in raw]
        raise SceneError(f"{where}: SDs given for some diameters but not {', '.join(missing)}")
    sd = {c: np.array(raw[c.replace("_um", "_sd_um")]) for c in values} if sd_columns else None
    return MeasuredCurve(np.array(raw["load"]), values, sd, str(path))


def write_curve(path: str | Path, load, values: dict, sd: dict | None = None, comments=()) -> None:
    """A CSV in the measured format: `# ` comment lines, then load, the diameters and their SDs."""
    columns = {"load": np.asarray(load), **values, **{c.replace("_um", "_sd_um"): s for c, s in (sd or {}).items()}}
    table = np.column_stack(list(columns.values()))
    lines = [f"# {c}" for c in comments] + [",".join(columns)]
    lines += [",".join(f"{v:.10g}" for v in row) for row in table]
    Path(path).write_text("\n".join(lines) + "\n")
