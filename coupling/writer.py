"""A coupled run's per-step files on 2 or more ranks, written by a child process of rank 0: the membrane samples
(membrane_<step>.csv), the ParaView surface (surfaces/cell_<step>.vtu) and the potential (potential_<step>.vtu);
and the VTU writer itself (numpy only, so that the child imports nothing else).

Why: their text and base64 are rank 0's own CPU between two steps. The CSV is np.savetxt's %.9g of 7056 x 11
numbers, 0.09 s a step at load 5 (27 ms idle); no file is rewritten, nothing recomputed, nothing fsync'ed: a single
`%` over all rows instead of savetxt's one per row took the same time, so the formatting itself is the cost. The
child does it on the core rank 1 leaves while it sleeps in rank 0's next mesh move or shell solve; rank 0 only
pickles the arrays (a thread writes them into the pipe, so rank 0 never waits for the child).

"A long run writes each converged step as it completes, so nothing is lost when it stops early": `drain()` returns
once every file asked for is in place (each written to a temporary file and renamed, in the order asked), and the
run drains at every stop (coupling.stops' record of an interruption, a failed step, --stop-after) and at its end.
The child runs in its own session and ignores SIGINT and SIGTERM: a Ctrl-C of the terminal's process group, or
mpirun's SIGTERM and its SIGKILL a second later, end the ranks but not the child, which writes what it was handed
and ends when its pipe closes. On one rank the files are written in the process (a second core, if any, is not the
run's, as for the mesh built ahead), by the same functions: the same bytes (tests/test_writer.py).
"""
from __future__ import annotations

import base64
import os
import pickle
import queue
import select
import signal
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path

import numpy as np

VTK_TRIANGLE, VTK_TETRA = 5, 10
_VTK_TYPES = {"f8": "Float64", "f4": "Float32", "i8": "Int64", "i4": "Int32", "u1": "UInt8"}


def _vtk_array(name: str, values: np.ndarray) -> bytes:
    """One binary DataArray: base64 of a UInt32 byte count and the little-endian values."""
    values = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    kind = _VTK_TYPES[values.dtype.str[1:]]
    components = f' NumberOfComponents="{values.shape[1]}"' if values.ndim == 2 else ""
    data = values.tobytes()
    head = f'<DataArray type="{kind}" Name="{name}"{components} format="binary">\n'.encode()
    return head + base64.b64encode(np.uint32(len(data)).tobytes() + data) + b"\n</DataArray>"


def write_vtu(path, points: np.ndarray, cells: np.ndarray, vtk_type: int, point_data: dict,
              cell_data: dict | None = None) -> None:
    """One kind of cell (vtk_type) with point and cell data as VTU, byte for byte meshio's binary uncompressed file
    less its comment line (tests/test_outputs.py)."""
    cells = np.asarray(cells, dtype=np.int64)
    blocks = [_vtk_array("connectivity", cells.ravel()),
              _vtk_array("offsets", cells.shape[1] * np.arange(1, len(cells) + 1, dtype=np.int64)),
              _vtk_array("types", np.full(len(cells), vtk_type, dtype=np.int64))]
    data = [_vtk_array(name, np.asarray(values)) for name, values in point_data.items()]
    head = ['<?xml version="1.0"?>', '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">',
            "<UnstructuredGrid>", f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(cells)}">', "<Points>"]
    parts = [*(line.encode() for line in head), _vtk_array("Points", np.asarray(points, dtype=float)),
             b"</Points>", b"<Cells>", *blocks, b"</Cells>", b"<PointData>", *data, b"</PointData>"]
    if cell_data:
        parts += [b"<CellData>", *(_vtk_array(name, np.asarray(v)) for name, v in cell_data.items()), b"</CellData>"]
    parts += [b"</Piece>", b"</UnstructuredGrid>", b"</VTKFile>", b""]
    Path(path).write_bytes(b"\n".join(parts))


def _atomic(write):
    def atomic(path, *args):
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        write(tmp, *args)
        os.replace(tmp, path)
    return atomic


def _samples_csv(path, table: np.ndarray, header: str) -> None:
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.9g")


# each kind of file: written to a temporary file, then renamed (a reader never sees half a file)
WRITERS = {"csv": _atomic(_samples_csv), "vtu": _atomic(write_vtu)}


class FileWriter:
    """write(kind, path, *args): WRITERS[kind](path, *args), in a child process (child=True) or here.
    `FileWriter.active` is the last child writer made in this process: the run in progress, whose files
    coupling.stops drains when it records a stop."""

    active: "FileWriter | None" = None

    def __init__(self, child: bool):
        self.child, self.pending = None, deque()  # the requests sent and not yet acknowledged, oldest first
        self.lock = threading.RLock()  # the main thread writes; coupling.stops' recording thread may drain
        if child:
            path = os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")])
            self.child = subprocess.Popen([sys.executable, "-m", "coupling.writer"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, start_new_session=True,
                                          env={**os.environ, "PYTHONPATH": path})
            self.acks = self.child.stdout.fileno()
            self.requests = queue.Queue()
            self.feeder = threading.Thread(target=self._feed, daemon=True, name="file-writer")
            self.feeder.start()
            FileWriter.active = self

    @classmethod
    def drain_active(cls) -> None:
        if cls.active is not None:
            cls.active.drain()

    def _feed(self):
        # a write to a child that died raises SIGPIPE, which PETSc's handler turns into an abort (coupling.fields.
        # ahead): blocked in this thread, the write fails with EPIPE instead, and drain writes the files here
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGPIPE})
        stdin = self.child.stdin
        try:
            while (request := self.requests.get()) is not None:
                stdin.write(request)
                stdin.flush()
            stdin.close()
        except OSError:
            pass

    def write(self, kind: str, path, *args) -> None:
        if self.child is None:
            WRITERS[kind](path, *args)
            return
        request = pickle.dumps((kind, str(path), *args), protocol=pickle.HIGHEST_PROTOCOL)
        with self.lock:
            self.pending.append(request)
            self.requests.put(request)
            self._acknowledged(wait=False)

    def _acknowledged(self, wait: bool) -> bool:
        """Drop the acknowledged requests from pending (waiting for all of them if wait); False if the child has
        ended before acknowledging them all."""
        while self.pending and (wait or select.select([self.acks], [], [], 0)[0]):
            acks = os.read(self.acks, len(self.pending))
            if not acks:
                return False
            for _ in acks:
                self.pending.popleft()
        return True

    def drain(self) -> None:
        """Return once every file asked for so far is written."""
        with self.lock:
            if self.child is not None and not self._acknowledged(wait=True):
                while self.pending:  # the child died: what it did not acknowledge is written here, in order
                    kind, path, *args = pickle.loads(self.pending.popleft())
                    WRITERS[kind](path, *args)

    def close(self) -> None:
        """Drain and end the child."""
        with self.lock:
            if self.child is None:
                return
            self.drain()
            self.requests.put(None)
            self.feeder.join()
            self.child.wait()
            self.child.stdout.close()
            self.child = None


def _child():
    # not the ranks' signals: they stop the run, and this process must still write the converged steps' files
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:  # it inherited rank 0's core; rank 1's is the one free while rank 0 works alone (shell_iga.assembly.any_core)
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (AttributeError, OSError):
        pass
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    stdin = sys.stdin.buffer
    while True:
        try:
            kind, path, *args = pickle.load(stdin)
        except EOFError:  # rank 0 closed the pipe (done, or ended)
            return
        WRITERS[kind](path, *args)
        try:
            out.write(b".")
            out.flush()
        except BrokenPipeError:  # rank 0 has ended: nobody waits, the files are still wanted
            pass


if __name__ == "__main__":
    _child()
