"""coupling.api (the README's example runs as written) and coupling.executors (an engine changes no result)."""
import re
from pathlib import Path

import numpy as np
import pytest

from coupling import api
from coupling.executors import SerialExecutor, make_executor, run_all
from coupling.scene import SceneError

ROOT = Path(__file__).resolve().parent.parent
COARSE = ["discretization.degree=2", "discretization.ctrl_per_dir=7", "discretization.grading_ratio=1",
          "tweezers.steps=2", "output.surface_samples_per_element=0"]


def test_readme_api_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- api-example.*?-->\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)  # another directory, with no scenes/ of its own (issue 22, item 19)
    namespace = {}
    exec(compile(block, "README.md", "exec"), namespace)
    res = namespace["res"]
    axial = res.column("axial_um")
    assert res.complete and len(axial) == 5
    assert axial[0] == pytest.approx(2 * 3.91, rel=1e-6)  # the rest state: the Evans-Fung cell's diameter
    assert np.all(np.diff(axial) > 0)  # a pulled cell lengthens with the force


def _axial(force: float, folder: str) -> float:
    scene = api.load_scene(ROOT / "scenes" / "optical_tweezers.toml", COARSE + [f"tweezers.force_pN={force}"])
    return api.run(scene, folder, overwrite=True).final["axial_um"]


def _job(args):
    return _axial(*args)


def test_two_process_workers_give_the_serial_results(tmp_path):
    jobs = [(30.0, str(tmp_path / "a")), (60.0, str(tmp_path / "b"))]
    serial = run_all(SerialExecutor(), _job, jobs)
    done = []
    with make_executor("process", 2) as pool:
        pooled = run_all(pool, _job, [(f, d + "_pool") for f, d in jobs], on_done=lambda i, r: done.append(i))
    assert pooled == serial  # the same deterministic runs, whichever engine ran them
    assert sorted(done) == [0, 1] and serial[1] > serial[0]


def test_run_all_raises_a_job_error_after_the_others_finish():
    seen = []

    def job(x):
        if x == 1:
            raise ValueError("bad job")
        return x

    with pytest.raises(ValueError, match="bad job"):
        run_all(SerialExecutor(), job, [0, 1, 2], on_done=lambda i, r: seen.append(r))
    assert sorted(seen) == [0, 2]


def test_unknown_executor_is_refused_by_name():
    with pytest.raises(SceneError, match="--executor = 'gpu'"):
        make_executor("gpu")
    with pytest.raises(SceneError, match="no_such_module"):
        make_executor("no_such_module:make")


def test_api_refuses_a_folder_of_another_run(tmp_path):
    scene = api.load_scene(ROOT / "scenes" / "optical_tweezers.toml", COARSE + ["tweezers.force_pN=20"])
    api.run(scene, tmp_path / "r")
    with pytest.raises(SceneError, match="holds an earlier run"):
        api.run(scene, tmp_path / "r")
    with pytest.raises(FileNotFoundError, match="no results.json"):
        api.Results.load(tmp_path / "nothing")


def test_a_serial_sweep_reports_each_job_before_running_the_next():
    events = []

    def job(x):
        events.append(("run", x))
        return x

    run_all(SerialExecutor(), job, [0, 1, 2], on_done=lambda i, r: events.append(("done", i)))
    assert events == [("run", 0), ("done", 0), ("run", 1), ("done", 1), ("run", 2), ("done", 2)]


def test_launch_failure_names_coupling_runs_own_error_line_before_mpiruns_banner():
    import subprocess

    def failed(stderr, code=1):
        return api.launch_failure(subprocess.CompletedProcess([], code, "", stderr))

    banner = "--------------------------------\nMPI_ABORT was invoked on rank 0\n--------------------------------\n"
    assert failed("error: voltage step to 2 V failed\n" + banner) == "exit 1: error: voltage step to 2 V failed"
    assert failed("Traceback ...\nZeroDivisionError: a bug\n---\n") == "exit 1: ZeroDivisionError: a bug"
    assert failed("", 3) == "exit 3: no message"
    assert failed("error: ignored when the run succeeded", 0) == ""


def test_run_all_keeps_every_failure_as_a_note_on_the_first():
    def job(x):
        if x:
            raise ValueError(f"bad job {x}")
        return x

    with pytest.raises(ValueError, match="bad job 1") as caught:
        run_all(SerialExecutor(), job, [0, 1, 2, 3])
    assert caught.value.__notes__ == ["job 2 also failed: ValueError: bad job 2",
                                      "job 3 also failed: ValueError: bad job 3",
                                      "3 of 4 jobs failed (the first, job 1, is raised)"]


@pytest.mark.parametrize("module, call", [
    ("studies.refinement_runs", lambda m, tmp: m.run_mechanics(
        m.RunSpec("study", "tw", "optical_tweezers.toml", ("tweezers.steps=1",)), tmp)),
    ("studies.spectrum", lambda m, tmp: m.run_job(m.Job("sphere", 1e5, (), str(tmp)))),
])
def test_a_programming_error_in_a_study_run_is_raised_and_a_failed_run_is_a_row(module, call, tmp_path, monkeypatch):
    import importlib

    from coupling.errors import RunFailed

    m = importlib.import_module(module)

    def broken(*args, **kwargs):
        raise TypeError("a bug")

    monkeypatch.setattr(m.api, "run", broken)
    with pytest.raises(TypeError, match="a bug"):
        call(m, tmp_path)

    def failed(*args, **kwargs):
        raise RunFailed("step 1 failed")

    monkeypatch.setattr(m.api, "run", failed)
    row = call(m, tmp_path)
    assert "RunFailed: step 1 failed" in str(row)
