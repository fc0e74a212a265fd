"""`python -m coupling.run [SCENE] [--set section.key=value ...] [--out DIR] [--resume DIR]`.

Runs one scene. The effects it lists decide what is built: a scene without `electric` imports neither gmsh nor
dolfinx. Bad input ends with a one-line error naming the key and exit code 2; a run that cannot reach a load step
says where it stopped, keeps every converged step and exits with code 1.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# The shell's sparse LU and small dense blocks gain nothing from BLAS threads, and two MPI ranks on two cores would
# oversubscribe them (measured: the tweezers run 16.8-24 s wall threaded, 13.9-17 s single-threaded). Must be set
# before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from coupling.errors import RunFailed
from coupling.scene import SceneError, effects, load_scene, resolve

DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "scenes" / "electrodeformation.toml"
INPUT_ERROR, RUN_FAILED = 2, 1


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for scene errors
        self.exit(INPUT_ERROR, f"error: {message}\n")


def parse_args(argv=None):
    p = _Parser(prog="python -m coupling.run", description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default=None, help=f"scene TOML (default {DEFAULT_SCENE.name})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--out", default=None, help="output folder (default results/<scene name>)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue a stopped run from its folder")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N converged load steps in all (as if interrupted; continue with --resume)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


def _rank() -> int:
    # Only the field needs MPI; a mechanics scene must not import mpi4py just to learn its rank.
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.resume:
            scene = resume_scene(Path(args.resume), args.overrides)
        else:
            scene = load_scene(args.scene or DEFAULT_SCENE, args.overrides)
        out = Path(args.resume or args.out or Path("results") / scene["scene"]["name"])
        fx = effects(scene)
        if "electric" in fx:
            from coupling.electric import run_electric as runner
        elif "tweezers" in fx:
            from coupling.mechanics import run_tweezers as runner
        else:
            raise SceneError(f"scene.effects = {sorted(fx)}: no load (add tweezers or electric)")
        if args.stop_after is not None and args.stop_after < 1:
            raise SceneError(f"--stop-after = {args.stop_after}: must be >= 1")
        runner(scene, out, resume=bool(args.resume), verbose=not args.quiet and _rank() == 0,
               stop_after=args.stop_after)
    except SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    except RunFailed as err:
        print(f"error: {err}", file=sys.stderr)
        return RUN_FAILED
    return 0


def resume_scene(folder: Path, overrides: list[str]) -> dict:
    """The resolved scene stored in a stopped run's results.json (a resolved scene is valid scene input)."""
    import json

    path = folder / "results.json"
    if not path.exists():
        raise SceneError(f"--resume = {str(folder)!r}: no results.json in that folder")
    return resolve(json.loads(path.read_text())["scene"], overrides)


if __name__ == "__main__":
    sys.exit(main())
