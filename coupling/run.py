"""`python -m coupling.run [SCENE] [--set section.key=value ...] [--out DIR [--overwrite]] [--resume DIR]`.

Runs one scene (the CLI of coupling.api). The effects it lists decide what is built: a scene without `electric` imports neither gmsh nor
dolfinx. Bad input (a scene key, a folder that holds another run, a resume that would change the problem) ends with
a one-line error naming the key and exit code 2; a run that cannot reach a load step says where it stopped, keeps
every converged step and exits with code 1; an interrupted one (Ctrl-C, or the SIGTERM of mpirun's) records where it
stopped, says how to continue and exits with code 130 (mpirun itself then exits 1). Under mpirun only rank 0 writes
(coupling.run_folder, coupling.outputs).
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
from pathlib import Path

# The shell's sparse LU and small dense blocks gain nothing from BLAS threads, and two MPI ranks on two cores would
# oversubscribe them (measured: the tweezers run 16.8-24 s wall threaded, 13.9-17 s single-threaded). Must be set
# before numpy loads OpenBLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from coupling.api import DEFAULT_SCENE, runner
from coupling.errors import RunFailed
from coupling.ranks import wait_for_root
from coupling.run_folder import check_state, prepare_new, resume_scene, stored_results
from coupling.budget import check_budget
from coupling.scene import MECHANICS, Scene, SceneError, load_scene, scene_warnings
from coupling.stops import INTERRUPTED, on_interrupt, record_stop, total_steps

INPUT_ERROR, RUN_FAILED = 2, 1


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for scene errors
        self.exit(INPUT_ERROR, f"error: {message}\n")


def parse_args(argv=None):
    p = _Parser(prog="python -m coupling.run", description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default=None, help=f"scene TOML (default {DEFAULT_SCENE.name})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--out", default=None, help="output folder (default results/<scene name>); must be new or empty")
    p.add_argument("--overwrite", action="store_true", help="clear the --out folder of an earlier run first")
    p.add_argument("--resume", default=None, metavar="DIR",
                   help="continue a stopped run from its folder (the problem may not change)")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="stop after N converged load steps in all (as if interrupted; continue with --resume)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


def _world() -> tuple[int, int]:
    """(rank, size) from the launcher's environment: a mechanics scene must not import mpi4py just to learn it."""
    for rank, size in (("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE"), ("PMI_RANK", "PMI_SIZE")):
        if rank in os.environ:
            return int(os.environ[rank]), int(os.environ.get(size, 1))
    return 0, 1


def main(argv=None) -> int:
    args = parse_args(argv)
    rank, size = _world()
    # Several ranks share one folder: all read the scene (the same on each), only rank 0 checks and writes the
    # folder. A mechanics scene has nothing to distribute, so under mpirun rank 0 runs it and the others wait.
    comm = None
    if size > 1:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    try:
        resolved, changed = _scene(args)
        scene = Scene.of(resolved)  # typed once: the run, its stops and its budget read this
        out = Path(args.resume or args.out or Path("results") / scene.name)
        fx = scene.effects
        go = runner(scene)
        if args.stop_after is not None and args.stop_after < 1:
            raise SceneError(f"--stop-after = {args.stop_after}: must be >= 1")
        # the shell's laws are the IGA shell's (coupling.budget); the triangle shell's cost is another's
        iga_shell = bool(set(MECHANICS) & fx) and scene.discretization.method == "iga"
        budget = check_budget(scene, iga_shell, size)
        _on_root(comm, lambda: _prepare(args, out))
    except SceneError as err:
        return _fail(rank, err, INPUT_ERROR)
    verbose = not args.quiet and rank == 0
    if verbose and size > 1:
        shell = set(MECHANICS) & fx
        print(f"[run] {size} ranks: " + (("the field solve is distributed over all of them, " + (
            "the shell is solved on rank 0" if shell else "and there is no shell")) if "electric" in fx else
            f"a mechanics scene has nothing to distribute: rank 0 runs it, the other {size - 1} wait"), flush=True)
    if verbose and args.resume:
        done = len(stored_results(out).get("steps", []))
        print(f"[run] resuming {out} after step {done} of {total_steps(scene)}", flush=True)
    if verbose and budget:
        print(budget, flush=True)
    for line in scene_warnings(resolved) if rank == 0 else ():
        print(f"warning: {line}", file=sys.stderr, flush=True)

    def run():
        go(scene, out, resume=bool(args.resume), verbose=verbose, stop_after=args.stop_after,
               resumed_with=changed)

    on_interrupt(scene, out, rank)
    try:
        if "electric" in fx or comm is None:
            run()
        else:
            _on_root(comm, run)
    except KeyboardInterrupt:  # recorded and said by the signal handler (coupling.stops)
        return INTERRUPTED
    except (SceneError, RunFailed) as err:
        if isinstance(err, RunFailed) and rank == 0:
            record_stop(scene, out)
        return _fail(rank, err, INPUT_ERROR if isinstance(err, SceneError) else RUN_FAILED)
    except Exception:
        if comm is None:
            raise
        # a bug on one rank of a collective run: the others would wait in the next collective for ever (seen: an
        # uncaught MeshQualityError left both ranks of a 3 V run spinning for an hour), so end them all
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(RUN_FAILED)
    return 0


def _scene(args) -> tuple[dict, dict]:
    if args.resume:
        return resume_scene(Path(args.resume), args.scene, args.overrides)
    return load_scene(args.scene or DEFAULT_SCENE, args.overrides), {}


def _prepare(args, out: Path) -> None:
    if args.resume and args.overwrite:
        raise SceneError("--overwrite with --resume: a resume continues its folder, it cannot clear it")
    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise SceneError(f"--out = {args.out!r} with --resume = {args.resume!r}: a resume writes into the folder it "
                         "continues (copy that folder first to keep the stopped run)")
    if args.resume:
        check_state(out)
    else:
        prepare_new(out, args.overwrite)


def _on_root(comm, work) -> None:
    """work() on rank 0 alone; every rank then raises what it raised there (a SceneError or RunFailed with the same
    message; anything else is re-raised with its traceback on rank 0 and ends the other ranks as RunFailed)."""
    if comm is None:
        return work()
    outcome, error = None, None
    if comm.rank == 0:
        try:
            work()
        except Exception as err:  # the other ranks must learn of it, or they would wait for ever
            outcome = (type(err) if isinstance(err, (SceneError, RunFailed)) else RunFailed, str(err))
            error = err
    wait_for_root(comm, poll_s=0.05)
    outcome = comm.bcast(outcome)
    if error is not None:
        raise error
    if outcome is not None:
        raise outcome[0](outcome[1])


def _fail(rank: int, err: Exception, code: int) -> int:
    if rank == 0:  # once, not once per rank
        print(f"error: {err}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
