"""Independent model runs (spectrum frequencies, fit evaluations, study rows) through a concurrent.futures executor.

`make_executor(spec, workers)` names the engine; the callers only submit jobs and collect futures, so on a cluster
the same command takes another engine by one option:
    --executor process          local processes (the default; spawned, so no MPI state is inherited)
    --executor serial           in this process, one after the other (the timing studies: no two runs share a core)
    --executor mpi              mpi4py.futures.MPIPoolExecutor (`mpiexec -n N python -m mpi4py.futures -m ...`)
    --executor dask:ADDRESS     a dask.distributed Client's executor (the scheduler at ADDRESS)
    --executor module:callable  any callable(workers) -> concurrent.futures.Executor
"""
from __future__ import annotations

import importlib
import multiprocessing
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed

from coupling.scene import SceneError


class SerialExecutor(Executor):
    """Runs each job at submit time in this process: the reference engine, and the one that times runs fairly."""

    def submit(self, fn, /, *args, **kwargs):
        future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as err:  # delivered through the future, as a pool would
            future.set_exception(err)
        return future


def make_executor(spec: str = "process", workers: int | None = None) -> Executor:
    """The executor that `spec` names (module docstring); `workers` is its size where the engine has one."""
    if spec == "serial":
        return SerialExecutor()
    if spec == "process":
        # spawn, not fork: a parent that has initialised MPI (or loaded dolfinx) must not be copied into workers
        return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    if spec == "mpi":
        from mpi4py.futures import MPIPoolExecutor

        return MPIPoolExecutor(max_workers=workers)
    if spec.startswith("dask:"):
        from dask.distributed import Client

        return Client(spec.split(":", 1)[1]).get_executor()
    if ":" in spec:
        module, name = spec.split(":", 1)
        try:
            factory = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise SceneError(f"--executor = {spec!r}: {err}") from None
        return factory(workers)
    raise SceneError(f"--executor = {spec!r}: must be serial, process, mpi, dask:ADDRESS or module:callable")


def run_all(executor: Executor, fn, jobs: list, on_done=None) -> list:
    """fn(job) for every job through the executor; results in the jobs' order. `on_done(index, result)` is called
    as each finishes (progress lines, a table row written at once); after all finish, the failed job of lowest index
    raises its exception, with every other failure as a note on it.
    A job already done when submitted (the serial engine runs it inside submit) is reported before the next one is
    submitted, so a serial sweep prints its progress as it goes, not all at the end."""
    results, errors, pending = [None] * len(jobs), [], {}

    def collect(future, i):
        try:
            results[i] = future.result()
        except Exception as err:
            errors.append((i, err))
            return
        if on_done is not None:
            on_done(i, results[i])

    for i, job in enumerate(jobs):
        future = executor.submit(fn, job)
        if future.done():
            collect(future, i)
        else:
            pending[future] = i
    for future in as_completed(pending):
        collect(future, pending[future])
    if errors:
        (first, error), others = min(errors, key=lambda e: e[0]), sorted(errors, key=lambda e: e[0])[1:]
        for i, err in others:  # none dropped: each other failure is a note on the one raised
            error.add_note(f"job {i} also failed: {type(err).__name__}: {err}")
        if others:
            error.add_note(f"{len(errors)} of {len(jobs)} jobs failed (the first, job {first}, is raised)")
        raise error
    return results
