"""Synthetic curves made by the model, in the measured format (studies.fit_data).

    python -m studies.synthetic SCENE --factor 1.25 --noise 0.02 --seed 1 --out curve.csv [--set ...] [--loads ...]

writes the model's diameters at `--factor` times the scene's network stiffness (studies.fit.stiffened), at the
run's own load steps (or `--loads`), with Gaussian noise of relative SD `--noise` on every value and that SD as the
`*_sd_um` columns: the data of the recovery tests and of docs/fitting.md's measured recoveries.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from coupling.api import Results
from coupling.errors import RunFailed
from coupling.run import INPUT_ERROR, RUN_FAILED, _Parser
from coupling.scene import SceneError
from studies.fit import interpolate, model_curve, prepared, stiffened
from studies.fit_data import DIAMETERS, write_curve


def noisy(values: dict, relative_sd: float, seed: int) -> tuple[dict, dict]:
    """Each value times (1 + relative_sd N(0, 1)) from one seeded generator, and the SDs relative_sd * value."""
    rng = np.random.default_rng(seed)
    sd = {c: relative_sd * np.abs(v) for c, v in values.items()}
    return {c: v + sd[c] * rng.standard_normal(v.size) for c, v in values.items()}, sd


def synthetic_curve(scene: dict, factor: float, folder: Path, loads=None) -> tuple[np.ndarray, dict]:
    """The model's diameters at `factor` times the scene's network stiffness: at its converged steps' loads (no
    interpolation), or interpolated at `loads` as the fit does."""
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

    p = _Parser(prog="python -m studies.synthetic", description=__doc__.splitlines()[0])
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
    print(f"[synthetic] {len(loads)} points -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
