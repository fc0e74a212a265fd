"""Rank 0 works alone while the other ranks wait for it (the scene's folder checks, a mechanics run, the IGA field
solve, gmsh, the shell). Imports no MPI itself: it is handed the communicator."""
from __future__ import annotations

import time

ROOT_DONE_TAG = 4242  # no other point-to-point message in the project


def wait_for_root(comm, poll_s: float = 0.01) -> None:
    """Called by every rank when rank 0's work is done: the other ranks sleep until rank 0 says so, polling every
    poll_s, since a blocking MPI wait spins a core at 100 %, which on a 2-core machine took CPU from rank 0's own
    solve whenever a third process ran (the mesh built ahead, the shell's second thread).

    A message, not a non-blocking barrier: a rank stopped by Ctrl-C (mpirun's SIGTERM) while rank 0 worked left the
    barrier in flight, and rank 0's next collective on the communicator (PETSc's at exit) matched it: "MPI Error in
    NBC subrequest", MPI_ERR_TRUNCATE, an MPI_ABORT (tests/test_interrupts.py, once the ranks waited here during the
    field solves). A message matches no collective. The interrupt is acted on once rank 0's message arrives, as in
    a blocking wait; if rank 0 stops first, mpirun ends this rank, as it did one blocked in a bcast."""
    if comm.rank == 0:
        for rank in range(1, comm.size):
            comm.send(None, dest=rank, tag=ROOT_DONE_TAG)
        return
    request = comm.irecv(source=0, tag=ROOT_DONE_TAG)
    interrupted = False
    while True:
        try:
            while not request.test()[0]:
                time.sleep(poll_s)
            break
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        raise KeyboardInterrupt
