"""How a run that ends before its last load step records it: `stopped` (where and why) and `remaining_steps` in
results.json, on a failed step (RunFailed) and on an interruption (SIGINT, or the SIGTERM by which mpirun passes
a Ctrl-C on to its ranks), and the one line that says how to continue.

The run in progress is found through coupling.outputs.RunOutput.active (rank 0's), so the solvers need not know
of signals. mpirun kills its ranks 1 s after that SIGTERM (Open MPI's odls_base_sigkill_timeout), and Python runs
a signal handler only between bytecodes: during a 4 s gmsh mesh the rank was killed before its handler ran and
nothing was recorded (measured). So the C-level handler's wakeup byte (signal.set_wakeup_fd) wakes a thread that
records the stop at once, while the main thread is still inside the C call (gmsh's ctypes calls and the sparse
solves release the GIL)."""
from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

from coupling.outputs import RunOutput
from coupling.writer import FileWriter
from coupling.scene import typed

INTERRUPTED = 130  # the shell's code for a process ended by SIGINT (128 + 2)
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# a converged step's commit in progress (depth) and a signal that came during it: see step_commit
_COMMIT = {"depth": 0, "pending": False, "recorded": None}
_COMMIT_LOCK = threading.RLock()  # held by the main thread while it commits; the recording thread waits for it


def total_steps(scene) -> int:
    """The load steps the scene (a Scene, or the resolved dict) asks for (tweezers or electric)."""
    s = typed(scene)
    return (s.tweezers or s.electric).steps


def record_stop(scene, folder, reason: str | None = None) -> RunOutput | None:
    """Add `remaining_steps` (and `stopped` = reason, when given) to the results.json of the run in progress in
    folder (None if it has not started: a failure before its first write has nothing to record)."""
    output = RunOutput.active
    if output is None or output.folder.resolve() != Path(folder).resolve():
        return None
    with output.lock:
        if reason is not None:
            output.results["stopped"] = reason
        output.set("remaining_steps", total_steps(scene) - len(output.steps))
    # then the converged steps' files: the record first, for mpirun kills the ranks a second after its SIGTERM and
    # the child's backlog may take longer under load (a drain first lost the record: tests/test_writer.py); the
    # child, in its own session, writes its files though its rank is killed
    FileWriter.drain_active()
    return output


def on_interrupt(scene, folder, rank: int) -> None:
    """From now on SIGINT and SIGTERM record the stop (rank 0), print the one line and raise KeyboardInterrupt in
    the main thread; a second signal ends the process at once (the default action). Call from the main thread."""
    read, write = os.pipe()
    os.set_blocking(write, False)
    recorded = threading.Event()

    def record():
        number = os.read(read, 1)[0]
        with _COMMIT_LOCK:  # a step being committed is recorded as done
            if rank == 0:
                output = RunOutput.active
                done = len(output.steps) if output is not None else 0
                record_stop(scene, folder, f"interrupted ({signal.Signals(number).name}) after step {done}")
                print(f"interrupted after step {done} of {total_steps(scene)}; continue with --resume {folder}",
                      file=sys.stderr, flush=True)
        recorded.set()

    def handler(signum, frame):
        for sig in _SIGNALS:
            signal.signal(sig, signal.SIG_DFL)
        if _COMMIT["depth"]:
            _COMMIT["pending"] = True  # raised when the step's files are both written
            return
        # the record on disk before anything (a finally's plot) runs; bounded, as the handler may run inside a
        # flush, whose lock the recording thread then waits for
        recorded.wait(2.0)
        raise KeyboardInterrupt

    _COMMIT["recorded"] = recorded
    threading.Thread(target=record, daemon=True, name="record-interrupt").start()
    signal.set_wakeup_fd(write, warn_on_full_buffer=False)
    for sig in _SIGNALS:
        signal.signal(sig, handler)


@contextmanager
def step_commit():
    """Write a converged step's results.json and state.npz inside this block: an interruption between the two left
    a folder that --resume refuses (seen in the suite under load: results.json at step 3, state.npz at step 2). A
    signal during the block is acted on at its end, and the recording thread waits for the block, so it records
    the step as done, matching state.npz."""
    with _COMMIT_LOCK:
        _COMMIT["depth"] += 1
        try:
            yield
        finally:
            _COMMIT["depth"] -= 1
    if not _COMMIT["depth"] and _COMMIT["pending"]:
        _COMMIT["pending"] = False
        if _COMMIT["recorded"] is not None:
            _COMMIT["recorded"].wait(2.0)
        raise KeyboardInterrupt
