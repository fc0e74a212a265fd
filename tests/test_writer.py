"""The per-step files written by a child process (coupling.writer): the same bytes as the synchronous writer's, all
of them on disk once drained, whatever happens to the child; and an interrupted 2-rank coupled run keeps every
converged step's files."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import child_env
from test_interrupts import interrupt_after, start

from coupling.membrane_csv import CSV_HEADER
from coupling.writer import VTK_TETRA, VTK_TRIANGLE, FileWriter

ROOT = Path(__file__).resolve().parent.parent


def requests(rng, n=3):
    """(kind, name, args) of n steps' CSV and VTU files, with values over many decades (the %.9g's exponents)."""
    out = []
    for k in range(n):
        table = rng.standard_normal((500, 11)) * 10.0 ** rng.integers(-9, 4, (500, 11))
        points, tets = rng.random((40, 3)), np.arange(40).reshape(-1, 4)
        out += [("csv", f"membrane_{k:03d}.csv", (table, CSV_HEADER)),
                ("vtu", f"potential_{k:03d}.vtu", (points, tets, VTK_TETRA, {"phi": rng.random(40)},
                                                   {"region": rng.integers(1, 3, 10).astype(np.int32)})),
                ("vtu", f"cell_{k:03d}.vtu", (points, rng.integers(0, 40, (30, 3)), VTK_TRIANGLE,
                                              {"displacement_um": rng.random((40, 3))}))]
    return out


def write_all(folder, child, rng, before_drain=None):
    folder.mkdir()
    files = FileWriter(child=child)
    for kind, name, args in requests(rng):
        files.write(kind, folder / name, *args)
    if before_drain is not None:
        before_drain(files)
    files.drain()
    on_disk = {p.name: p.read_bytes() for p in folder.iterdir()}
    files.close()
    return on_disk


def test_the_childs_files_are_the_synchronous_writers_byte_for_byte(tmp_path):
    here = write_all(tmp_path / "here", False, np.random.default_rng(7))
    child = write_all(tmp_path / "child", True, np.random.default_rng(7))
    assert len(here) == 9 and child == here  # every file, no temporary left, the same bytes
    # and the CSV is np.savetxt's, as MembraneField.write_csv wrote it before
    table = requests(np.random.default_rng(7))[0][2][0]
    np.savetxt(tmp_path / "savetxt.csv", table, delimiter=",", header=CSV_HEADER, comments="", fmt="%.9g")
    assert (tmp_path / "savetxt.csv").read_bytes() == here["membrane_000.csv"]


def test_drained_files_are_on_disk_though_the_child_is_signalled_or_killed(tmp_path):
    here = write_all(tmp_path / "here", False, np.random.default_rng(8))
    # the ranks' signals do not end it (a Ctrl-C, mpirun's SIGTERM): it writes what it was handed
    ignored = write_all(tmp_path / "signalled", True, np.random.default_rng(8),
                        lambda files: [files.child.send_signal(s) for s in (signal.SIGINT, signal.SIGTERM)])
    assert ignored == here
    # a child that dies: drain writes what it did not acknowledge in this process
    killed = write_all(tmp_path / "killed", True, np.random.default_rng(8),
                       lambda files: (files.child.kill(), files.child.wait()))
    assert killed == here


def test_the_child_finishes_its_files_after_its_parent_is_killed(tmp_path):
    # rank 0 killed (mpirun's SIGKILL a second after its SIGTERM): the child, in its own session, still writes
    # everything it was handed and ends when the pipe closes
    folder = tmp_path / "orphan"
    code = f"""
import numpy as np, os, signal, sys
sys.path.insert(0, {str(ROOT / "tests")!r})
from pathlib import Path
from test_writer import requests
from coupling.writer import FileWriter
folder = Path({str(folder)!r}); folder.mkdir()
files = FileWriter(child=True)
for kind, name, args in requests(np.random.default_rng(9)):
    files.write(kind, folder / name, *args)
print(files.child.pid, flush=True)
import time; time.sleep(0.5)  # the feeder has handed the requests over (a pipe write of ~60 KB)
os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=child_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    child = int(proc.stdout.split()[0])
    for _ in range(100):  # the orphan ends once it has written everything
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    here = write_all(tmp_path / "here", False, np.random.default_rng(9))
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == here


COARSE = ["discretization.degree=2", "discretization.ctrl_per_dir=8", "electric.steps=40", "electric.voltage_V=1.2",
          "field_mesh.element='P1'", "field_mesh.geometry_order=1", "field_mesh.membrane_size_um=0.8",
          "field_mesh.max_size_um=5.0"]


@pytest.mark.mpi
def test_an_interrupted_two_rank_coupled_run_has_every_converged_steps_files(tmp_path):
    folder = tmp_path / "run"
    proc = start(["mpirun", "-n", "2", sys.executable, "-m", "coupling.run", "scenes/electrodeformation.toml",
                  *[a for s in COARSE for a in ("--set", s)], "--out", str(folder)])
    _, err = interrupt_after(proc, "[coupled] step  2/40")  # mpirun: SIGTERM to the ranks, SIGKILL a second later
    results = json.loads((folder / "results.json").read_text())
    done = len(results["steps"])
    # interrupted: the record of the stop itself is tests/test_interrupts.py's (here, a coupled run on 2 ranks, it
    # was missing in 1 of 9 tries on main as on this branch: mpirun's kill came first; not traced)
    assert 2 <= done < 40, err
    time.sleep(1.0)  # an orphaned child (its rank killed) may still be renaming its last file
    rows = [(folder / f"membrane_{step:03d}.csv").read_text().splitlines() for step in range(1, done + 1)]
    assert all(r[0] == CSV_HEADER and len(r) == len(rows[0]) > 100 for r in rows)  # one row per quadrature point
    assert all(len(np.array(r[-1].split(","), dtype=float)) == 11 for r in rows)  # complete to the last row
    for step in range(1, done + 1):
        for name in (f"potential_{step:03d}.vtu", f"surfaces/cell_{step:03d}.vtu"):
            assert (folder / name).read_bytes().endswith(b"</VTKFile>\n"), name
    assert not list(folder.rglob("*.tmp"))
