"""The measured curve a fit takes (coupling.measured's CSV, checked for fitting) and synthetic curves made by the model.

    python -m coupling.fit_data SCENE --factor 1.25 --noise 0.02 --seed 1 --out curve.csv [--set ...] [--loads ...]

writes the model's diameters at `--factor` times the scene's network stiffness (coupling.fit.stiffened), at the
run's own load steps (or `--loads`), with Gaussian noise of relative SD `--noise` on every value and that SD as the
`*_sd_um` columns: the data of the recovery tests and of the README's measured recoveries.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coupling.measured import read_measured_csv
from coupling.scene import SceneError
from coupling.errors import RunFailed
from coupling.run import INPUT_ERROR, RUN_FAILED, _Parser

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


def noisy(values: dict, relative_sd: float, seed: int) -> tuple[dict, dict]:
    """Each value times (1 + relative_sd N(0, 1)) from one seeded generator, and the SDs relative_sd * value."""
    rng = np.random.default_rng(seed)
    sd = {c: relative_sd * np.abs(v) for c, v in values.items()}
    return {c: v + sd[c] * rng.standard_normal(v.size) for c, v in values.items()}, sd


def synthetic_curve(scene: dict, factor: float, folder: Path, loads=None) -> tuple[np.ndarray, dict]:
    """The model's diameters at `factor` times the scene's network stiffness: at its converged steps' loads (no
    interpolation), or interpolated at `loads` as the fit does."""
    from coupling.api import Results
    from coupling.fit import interpolate, model_curve, prepared, stiffened

    curve = model_curve(stiffened(prepared(scene), factor), folder)
    if not curve["complete"]:
        raise RunFailed(f"the truth run (factor {factor:g}) stopped at load {curve['load'][-1]:g}, before the "
                        f"scene's last ({Results.load(folder).stopped}): a shortened curve is not written; "
                        f"see {folder}")
    if loads is None:
        return curve["load"][1:], {c: curve[c][1:] for c in DIAMETERS}  # the steps, not the rest state
    loads = np.asarray(loads, dtype=float)
    return loads, {c: interpolate(curve, c, loads) for c in DIAMETERS}


def main(argv=None) -> int:
    from coupling import api

    p = _Parser(prog="python -m coupling.fit_data", description=__doc__.splitlines()[0])
    p.add_argument("scene")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--factor", type=float, required=True, help="network stiffness factor of the synthetic cell")
    p.add_argument("--noise", type=float, default=0.0, help="relative SD of the Gaussian noise (0.02: 2 %%)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--loads", type=float, nargs="*", default=None, help="loads (default: the run's steps)")
    p.add_argument("--out", required=True, help="the CSV to write")
    args = p.parse_args(argv)
    try:
        if not args.noise >= 0:
            raise SceneError(f"--noise = {args.noise:g}: a relative SD must be >= 0 (0: no noise)")
        if not args.factor > 0:
            raise SceneError(f"--factor = {args.factor:g}: a stiffness factor must be > 0")
        scene = api.load_scene(args.scene, args.overrides)
        out = Path(args.out)
        loads, values = synthetic_curve(scene, args.factor, out.with_suffix(".run"), args.loads)
    except SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    except RunFailed as err:
        print(f"error: {err}", file=sys.stderr)
        return RUN_FAILED
    values, sd = noisy(values, args.noise, args.seed) if args.noise > 0 else (values, None)
    write_curve(out, loads, values, sd, comments=[
        f"synthetic: {args.scene} {' '.join('--set ' + o for o in args.overrides)}",
        f"network stiffness factor {args.factor:g}, Gaussian noise {100 * args.noise:g} % (seed {args.seed})"])
    print(f"[fit_data] {len(loads)} points -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
