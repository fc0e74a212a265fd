"""Interrupted runs (issue 22, item 1): Ctrl-C of one process and of mpirun ends with one line, a `stopped` record
and `remaining_steps`, and the folder resumes."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
ENV = child_env(OPENBLAS_NUM_THREADS="1")


def start(command):
    return subprocess.Popen(command, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def interrupt_after(proc, marker: str, pid: int | None = None, timeout_s: float = 300):
    """SIGINT to pid (default: proc) once stdout shows marker; (stdout, stderr) of the finished process."""
    t0, seen = time.time(), []
    for line in proc.stdout:
        seen.append(line)
        if marker in line:
            break
        assert time.time() - t0 < timeout_s, "".join(seen)
    else:
        pytest.fail("the run ended before the marker: " + "".join(seen) + proc.stderr.read())
    time.sleep(0.3)  # into the next step's solve
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return "".join(seen) + out, err


def test_ctrl_c_of_one_process_records_the_stop_says_how_to_continue_and_resumes(tmp_path):
    folder = tmp_path / "tw"
    proc = start([sys.executable, "-m", "coupling.run", "scenes/optical_tweezers.toml",
                  "--set", "output.surface_samples_per_element=0", "--out", str(folder)])
    _, err = interrupt_after(proc, "step  2/16")
    assert proc.returncode == 130, err
    results = json.loads((folder / "results.json").read_text())
    done = len(results["steps"])
    assert done >= 2 and "interrupted" in results["stopped"]
    assert results["remaining_steps"] == 16 - done
    assert err.strip().splitlines() == [f"interrupted after step {done} of 16; continue with --resume {folder}"]
    resumed = subprocess.run([sys.executable, "-m", "coupling.run", "--resume", str(folder), "--quiet",
                              "--stop-after", str(done + 1)], cwd=ROOT, env=ENV, capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    results = json.loads((folder / "results.json").read_text())
    assert "stopped" not in results and results["remaining_steps"] == 16 - done - 1
    assert [s["step"] for s in results["steps"]] == list(range(1, done + 2))


@pytest.mark.mpi
def test_ctrl_c_of_mpirun_records_the_stop_on_rank_0_and_prints_one_line(tmp_path):
    folder = tmp_path / "field"
    sets = ["field_mesh.element='P1'", "field_mesh.geometry_order=1", "field_mesh.membrane_size_um=1.0",
            "electric.steps=8", "output.surface_samples_per_element=0"]
    proc = start(["mpirun", "-n", "2", sys.executable, "-m", "coupling.run", "scenes/sphere_field.toml",
                  *[a for s in sets for a in ("--set", s)], "--out", str(folder)])
    out, err = interrupt_after(proc, "[field] step 1 ")
    assert "[run] 2 ranks: the field solve is distributed over all of them, and there is no shell" in out  # item 15
    # mpirun passes the SIGINT on to its ranks as SIGTERM and then exits 1 whatever they return
    assert proc.returncode != 0
    results = json.loads((folder / "results.json").read_text())
    done = len(results["steps"])
    assert "interrupted (SIGTERM)" in results["stopped"] and results["remaining_steps"] == 8 - done
    assert err.strip().splitlines() == [f"interrupted after step {done} of 8; continue with --resume {folder}"]


def test_importing_the_mesher_keeps_the_runs_sigint_handler():
    """gmsh 4.8 sets SIGINT to the default action on import, until its first finalize: a Ctrl-C during a run's
    first mesh killed the process unrecorded."""
    code = ("import signal; mine = lambda *a: None; signal.signal(signal.SIGINT, mine); import meshes.domain; "
            "print(signal.getsignal(signal.SIGINT) is mine)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=ENV)
    assert out.stdout.strip() == "True", out.stderr


def test_ctrl_c_of_one_process_field_run_while_it_meshes_is_recorded(tmp_path):
    """A one-process field run, interrupted while gmsh meshes its second level (about 4 s of the step)."""
    folder = tmp_path / "field"
    sets = ["field_mesh.element='P1'", "field_mesh.geometry_order=1", "field_mesh.membrane_size_um=1.0",
            "electric.steps=4", "output.surface_samples_per_element=0"]
    proc = start([sys.executable, "-m", "coupling.run", "scenes/sphere_field.toml",
                  *[a for s in sets for a in ("--set", s)], "--out", str(folder)])
    _, err = interrupt_after(proc, "[field] step 1 ")
    assert proc.returncode == 130, err
    results = json.loads((folder / "results.json").read_text())
    assert "interrupted (SIGINT)" in results["stopped"] and results["remaining_steps"] == 4 - len(results["steps"])
    assert err.strip().splitlines() == [f"interrupted after step {len(results['steps'])} of 4; continue with "
                                        f"--resume {folder}"]


def test_a_signal_while_a_step_is_committed_waits_for_both_files(tmp_path):
    """A Ctrl-C between results.json and state.npz left a folder --resume refuses: inside step_commit the signal
    is recorded after the block, with the step the block wrote counted as done."""
    code = f"""
import os, signal, sys, time
from coupling.api import load_scene
from coupling.outputs import RunOutput
from coupling.stops import on_interrupt, step_commit
scene = load_scene("scenes/optical_tweezers.toml")
class Output:  # the run in progress, as record_stop finds it
    folder, steps, results = __import__("pathlib").Path({str(tmp_path)!r}), [1, 2], {{}}
    lock = __import__("threading").Lock()
    def set(self, key, value): self.results[key] = value
RunOutput.active = output = Output()
on_interrupt(scene, output.folder, rank=0)
try:
    with step_commit():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.5)  # the recording thread and the handler have run by now, if they were going to
        output.steps.append(3)
        print("committed", flush=True)
except KeyboardInterrupt:
    print("raised after", output.results["stopped"], output.results["remaining_steps"], flush=True)
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert out.stdout.split("\n")[:2] == ["committed", "raised after interrupted (SIGINT) after step 3 13"], out
    assert out.stderr.strip().endswith("interrupted after step 3 of 16; continue with --resume " + str(tmp_path))


def test_a_sigterm_to_the_process_group_is_recorded_like_a_ctrl_c(tmp_path):
    """`timeout` (and a kill of the group) sends SIGTERM to the run and its plotting child alike: the run must still
    record the stop in one line, the child still draw the plot (it ended with -15 before, a traceback)."""
    folder = tmp_path / "tw"
    proc = start([sys.executable, "-m", "coupling.run", "scenes/optical_tweezers.toml",
                  "--set", "discretization.ctrl_per_dir=16", "--set", "output.surface_samples_per_element=0",
                  "--out", str(folder)])
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if "step  1/16" in line:
            break
    else:
        pytest.fail("the run ended before its first step: " + "".join(seen) + proc.stderr.read())
    os.killpg(proc.pid, signal.SIGTERM)  # the group: the run and the plotting child
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    results = json.loads((folder / "results.json").read_text())
    done = len(results["steps"])
    assert "interrupted (SIGTERM)" in results["stopped"] and results["remaining_steps"] == 16 - done
    assert err.strip().splitlines() == [f"interrupted after step {done} of 16; continue with --resume {folder}"]
    assert (folder / "diameters.png").stat().st_size > 0
