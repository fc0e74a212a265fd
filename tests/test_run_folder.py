"""Output folders and resumes (issue 12): one run per folder, a resume that cannot change the problem, a resumed
folder that reads as an uninterrupted one, an early stop that says so, and mechanics scenes under mpirun."""
import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_input_error, child_env

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "optical_tweezers.toml"
# uniform knots: the scene's grading is tuned for its p = 3, 10 x 10 net, and on p = 2, 8 x 8 it would leave the
# meridian fitted to 0.31 um, which membrane_patch refuses
SMALL = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
         "--set", "discretization.grading_ratio=1", "--set", "tweezers.steps=3", "--set", "tweezers.force_pN=60"]
ENV = child_env(OPENBLAS_NUM_THREADS="1")


def run(*args, ranks=1):
    command = [sys.executable, "-m", "coupling.run", *args]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks)] + command
    return subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=600)


def results(folder):
    return json.loads((Path(folder) / "results.json").read_text())


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """A run stopped after its first of three steps: the folder every resume test starts from (copied)."""
    folder = tmp_path_factory.mktemp("stopped") / "run"
    out = run(str(SCENE), *SMALL, "--out", str(folder), "--stop-after", "1", "--quiet")
    assert out.returncode == 0, out.stderr
    return folder, out


@pytest.fixture
def stopped(stopped_run, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(stopped_run[0], folder)
    return folder


# ---- 1. a mechanics scene under mpirun -----------------------------------------------------------------------

@pytest.mark.mpi
def test_mechanics_scene_under_mpirun_runs_once_and_says_how_the_ranks_are_used(tmp_path):
    out = run(str(SCENE), *SMALL, "--out", str(tmp_path / "tw"), ranks=2)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("[run] 2 ranks") == 1 and "rank 0 runs it, the other 1 wait" in out.stdout
    assert out.stdout.count("[tweezers] step  3/3") == 1
    assert [s["load"] for s in results(tmp_path / "tw")["steps"]] == [20.0, 40.0, 60.0]
    assert not list((tmp_path / "tw").glob("*.tmp"))


@pytest.mark.mpi
def test_bad_input_under_mpirun_is_one_line_exit_2(tmp_path):
    out = run(str(SCENE), "--set", "tweezers.force_pN=-1", "--out", str(tmp_path / "x"), ranks=2)
    assert out.returncode == 2
    assert [line for line in out.stderr.splitlines() if line.startswith("error:")] == \
        ["error: tweezers.force_pN = -1: must be >= 0"]


# ---- 2. a reused --out ----------------------------------------------------------------------------------------

def test_a_folder_holding_another_run_is_refused_unless_overwrite(stopped):
    before = sorted(p.name for p in stopped.rglob("*"))
    refused = run(str(SCENE), *SMALL, "--out", str(stopped), "--quiet")
    assert_input_error(refused, "--out", str(stopped), "--overwrite")
    assert sorted(p.name for p in stopped.rglob("*")) == before  # nothing written
    (stopped / "surfaces" / "cell_099.vtu").write_text("left by an earlier run")
    cleared = run(str(SCENE), *SMALL, "--out", str(stopped), "--overwrite", "--quiet")
    assert cleared.returncode == 0, cleared.stderr
    assert not (stopped / "surfaces" / "cell_099.vtu").exists()
    assert len(results(stopped)["steps"]) == 3


def test_overwrite_never_clears_a_folder_that_is_not_a_run(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    out = run(str(SCENE), *SMALL, "--out", str(tmp_path), "--overwrite", "--quiet")
    assert_input_error(out, "--out", "not a run's output")
    assert (tmp_path / "notes.txt").read_text() == "mine"


# ---- 3. a resume may not change the problem -------------------------------------------------------------------

@pytest.mark.parametrize("override, key", [("tweezers.force_pN=300", "tweezers.force_pN"),
                                           ("tweezers.steps=20", "tweezers.steps"),
                                           ("material.kc_kBT=10", "material.kc_kBT")])
def test_resume_refuses_a_changed_problem_naming_the_key(stopped, override, key):
    before = (stopped / "results.json").read_text()
    out = run("--resume", str(stopped), "--set", override, "--quiet")
    assert_input_error(out, key, "cannot change the problem")
    assert (stopped / "results.json").read_text() == before


def test_resume_with_a_different_scene_file_is_refused(stopped):
    # the scene file without SMALL's overrides is another problem (p = 3, 24 x 24, 16 steps to 200 pN)
    out = run(str(SCENE), "--resume", str(stopped), "--quiet")
    assert_input_error(out, "discretization.ctrl_per_dir", "cannot change the problem")


def test_resume_may_change_iteration_limits_and_records_them(stopped):
    out = run("--resume", str(stopped), "--set", "solver.max_iterations=40", "--quiet")
    assert out.returncode == 0, out.stderr
    r = results(stopped)
    assert r["resumed_with"] == {"solver.max_iterations": 40}
    assert r["scene"]["solver"]["max_iterations"] == 30 and len(r["steps"]) == 3


def test_resume_refuses_a_state_that_is_not_results_last_step(stopped, tmp_path):
    other = tmp_path / "other"
    assert run(str(SCENE), *SMALL, "--out", str(other), "--quiet").returncode == 0
    shutil.copy(other / "state.npz", stopped / "state.npz")  # step 3 beside results.json's step 1
    assert_input_error(run("--resume", str(stopped), "--quiet"), "state.npz is step 3", "last step is 1")
    (stopped / "state.npz").unlink()
    assert_input_error(run("--resume", str(stopped), "--quiet"), "no state.npz")


# ---- 4. a resumed folder is an uninterrupted one --------------------------------------------------------------

def without_wall_times(obj):
    if isinstance(obj, dict):
        return {k: without_wall_times(v) for k, v in obj.items() if k != "wall_s"}
    if isinstance(obj, list):
        return [without_wall_times(v) for v in obj]
    return obj


def history(folder):
    with (Path(folder) / "history.csv").open() as fh:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(fh)]


def test_a_resumed_folder_equals_an_uninterrupted_one(stopped, tmp_path):
    full = tmp_path / "full"
    assert run(str(SCENE), *SMALL, "--out", str(full), "--quiet").returncode == 0
    assert run("--resume", str(stopped), "--quiet").returncode == 0
    assert without_wall_times(results(stopped)) == without_wall_times(results(full))
    assert history(stopped) == history(full)
    assert (stopped / "cell.pvd").read_text() == (full / "cell.pvd").read_text()
    assert "cell_000.vtu" in (stopped / "cell.pvd").read_text()  # the rest state stays in the series
    for vtu in sorted((full / "surfaces").glob("*.vtu")):
        assert (stopped / "surfaces" / vtu.name).read_bytes() == vtu.read_bytes(), vtu.name


# ---- 5. stopping early is not finishing -----------------------------------------------------------------------

def test_stop_after_says_how_many_steps_remain(stopped_run, stopped):
    _, out = stopped_run
    assert out.returncode == 0
    assert "stopped after step 1 of 3 as asked: 2 steps remain" in out.stdout  # even with --quiet
    assert "done" not in out.stdout
    assert results(stopped)["remaining_steps"] == 2
    assert run("--resume", str(stopped), "--quiet").returncode == 0
    assert results(stopped)["remaining_steps"] == 0


# ---- 6. what a mechanician needs in the outputs ---------------------------------------------------------------

@pytest.fixture(scope="module")
def full_small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("full") / "run"
    assert run(str(SCENE), *SMALL, "--out", str(folder), "--quiet").returncode == 0
    return folder


def test_results_give_the_resolved_material_with_units(full_small_run):
    m = results(full_small_run)["mechanics"]["material"]
    # Table 2, set 1: L_max 166.1 nm, L_0 75.5 nm, p 18.7 nm, T = 296 K; k_c = 48.9 k_B T
    assert m["L_max_nm"] == pytest.approx(166.1) and m["L0_nm"] == pytest.approx(75.5)
    assert m["persistence_nm"] == pytest.approx(18.7) and m["temperature_K"] == 296.0
    assert m["kc_pN_um"] == pytest.approx(48.9 * 1.380649e-5 * 296.0)
    assert all(v is not None for v in m.values())


def test_history_starts_at_the_rest_state_and_reports_area_and_volume(full_small_run):
    r = results(full_small_run)
    rest = r["rest"]
    assert rest["load"] == 0.0 and rest["axial_um"] == pytest.approx(2 * 3.91)  # the Evans-Fung disc at rest
    assert rest["area_change"] == 0.0 and rest["volume_change"] == 0.0
    # the Evans-Fung shape of radius 3.91 um: about 134 um^2 and 94 um^3 (docs/paper_gaps.md)
    assert rest["area_um2"] == pytest.approx(134.1, abs=0.5) and rest["volume_um3"] == pytest.approx(94.1, abs=0.5)
    rows = history(full_small_run)
    assert [float(x["load"]) for x in rows] == [0.0, 20.0, 40.0, 60.0]
    for s in r["steps"]:
        assert s["area_um2"] == pytest.approx(rest["area_um2"] * (1 + s["area_change"]))
        # the volume penalty holds the volume far tighter than the area penalty holds the area
        assert abs(s["volume_change"]) < 1e-3 < s["area_change"] < 0.05


def test_surfaces_carry_principal_stretches_and_area_change(full_small_run):
    import meshio

    rest, loaded = (meshio.read(full_small_run / "surfaces" / f"cell_00{k}.vtu") for k in (0, 3))
    # p = 2 on 8 x 8: 6 knot spans per direction, 2 samples each plus one, 8 octants
    assert rest.points.shape == (8 * 13 * 13, 3)
    for name in ("stretch_1", "stretch_2", "area_change"):  # the reference state
        assert np.allclose(rest.point_data[name], {"area_change": 0.0}.get(name, 1.0), atol=1e-9), name
    l1, l2 = (loaded.point_data[f"stretch_{k}"].ravel() for k in (1, 2))
    assert np.all(l1 >= l2) and l1.max() > 1.05  # the beads stretch the membrane near the contact
    area_change = loaded.point_data["area_change"].ravel()
    assert np.allclose(area_change, l1 * l2 - 1)
    # the reference is stress-free; under load the local area penalty (k_s = 436 of the area modulus K = 448 pN/um,
    # set 1) dominates the mean tension, which therefore follows the area change
    assert np.abs(rest.point_data["tension_pN_per_um"]).max() < 1e-9
    tension = loaded.point_data["tension_pN_per_um"].ravel()
    assert tension.max() > 0 and np.corrcoef(tension, area_change)[0, 1] > 0.95


def test_surface_sampling_is_selectable_and_can_be_switched_off(tmp_path):
    out = run(str(SCENE), *SMALL, "--set", "output.surface_samples_per_element=0", "--out", str(tmp_path / "off"),
              "--quiet")
    assert out.returncode == 0, out.stderr
    assert not (tmp_path / "off" / "surfaces").exists() and not (tmp_path / "off" / "cell.pvd").exists()
    assert len(results(tmp_path / "off")["steps"]) == 3


def test_field_scene_resumes_and_writes_the_traction_and_jump_on_the_whole_cell(tmp_path):
    import meshio

    from coupling.fields.interface import exact_sphere
    from coupling.run import main
    from coupling.scene import load_scene

    overrides = ["field_mesh.element='P1'", "field_mesh.geometry_order=1", "field_mesh.membrane_size_um=1.0",
                 "electric.steps=2"]
    # stopped after the first field level and resumed: the levels are independent, the second is still solved
    assert main([str(ROOT / "scenes" / "sphere_field.toml"), *[a for o in overrides for a in ("--set", o)],
                 "--out", str(tmp_path), "--quiet", "--stop-after", "1"]) == 0
    assert results(tmp_path)["remaining_steps"] == 1
    assert main(["--resume", str(tmp_path), "--quiet"]) == 0
    assert [s["load"] for s in results(tmp_path)["steps"]] == [5e4, 1e5]
    assert "surfaces/cell_002.vtu" in (tmp_path / "cell.pvd").read_text()
    cell = meshio.read(tmp_path / "surfaces" / "cell_002.vtu")
    x, jump = cell.points, cell.point_data["jump_re_V"].ravel() + 1j * cell.point_data["jump_im_V"].ravel()
    # all eight octants, the jump odd in z like the exact one, the traction a mirrored vector field
    exact = exact_sphere(load_scene(ROOT / "scenes" / "sphere_field.toml", overrides), 1e5).jump(x)
    top = x[:, 2] > 0.5
    assert np.all(np.sign(jump.real[top]) == np.sign(exact.real[top]))
    assert np.abs(jump - exact).max() < 0.1 * np.abs(exact).max()  # coarse P1 (jump_rel_l2 measured 4 %)
    f = cell.point_data["traction_Pa"]
    mirror = np.argmin(np.linalg.norm(x[None, :, :] - (x[top][:50] * [1, 1, -1])[:, None, :], axis=2), axis=1)
    assert np.allclose(f[mirror], f[top][:50] * [1, 1, -1], atol=1e-9 * np.abs(f).max())


def test_diameters_plot_takes_measured_data_and_bad_data_is_refused(tmp_path):
    data = tmp_path / "measured.csv"
    data.write_text("# bead force and diameters\nload,axial_um,axial_sd_um\n20,9.5,0.3\n60,11.5,0.4\n")
    out = run(str(SCENE), *SMALL, "--set", f"output.measured_csv='{data}'", "--out", str(tmp_path / "m"), "--quiet")
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "m" / "diameters.png").stat().st_size > 1000
    data.write_text("load,axial_um\n20,nan\n")
    bad = run(str(SCENE), *SMALL, "--set", f"output.measured_csv='{data}'", "--out", str(tmp_path / "b"), "--quiet")
    assert_input_error(bad, "output.measured_csv", "row 1, axial_um", "not a finite number")
    data.write_text("load,transverse_um\n20,7\n")
    bad = run(str(SCENE), *SMALL, "--set", f"output.measured_csv='{data}'", "--out", str(tmp_path / "c"), "--quiet")
    assert_input_error(bad, "output.measured_csv", "missing column(s) axial_um")
