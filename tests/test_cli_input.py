"""Input coupling.run must refuse or warn about before it computes (issue 22, items 3, 4, 6, 7, 8, 18): one line
naming the key or the option, exit 2."""
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import assert_input_error, child_env

from coupling.scene import SceneError, load_scene, scene_warnings

ROOT = Path(__file__).resolve().parent.parent
TWEEZERS = "scenes/optical_tweezers.toml"
SMALL = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
         "--set", "discretization.grading_ratio=1", "--set", "tweezers.steps=2", "--set", "tweezers.force_pN=40"]


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "coupling.run", *args], capture_output=True, text=True, cwd=ROOT,
                          env=child_env(OPENBLAS_NUM_THREADS="1"), timeout=timeout)


@pytest.mark.parametrize("folder, why", [("/proc/x", "No such file or directory"), ("/dev/null/x", "Not a directory")])
def test_an_out_folder_that_cannot_be_written_is_refused(folder, why):
    assert_input_error(run(TWEEZERS, *SMALL, "--out", folder, "--quiet"), f"--out = '{folder}'", why)


def test_resume_with_another_out_is_refused(tmp_path):
    assert run(TWEEZERS, *SMALL, "--out", str(tmp_path / "a"), "--stop-after", "1", "--quiet").returncode == 0
    assert_input_error(run("--resume", str(tmp_path / "a"), "--out", str(tmp_path / "b")), "--out =", "--resume =")
    assert not (tmp_path / "b").exists()


def test_a_voltage_far_beyond_electroporation_is_refused_and_a_high_one_warned_about():
    with pytest.raises(SceneError, match=r"electric.voltage_V = 2000: induces up to 587 V across the membrane"):
        load_scene(ROOT / "scenes" / "electrodeformation.toml", ["electric.voltage_V=2000"])
    # 1.5 E R with E = 5 V / 20 um and R = 3.91 um: 1.47 V, over the ~1 V of electroporation
    (line,) = scene_warnings(load_scene(ROOT / "scenes" / "electrodeformation.toml", ["electric.voltage_V=5"]))
    assert line.startswith("electric.voltage_V = 5 induces up to 1.47 V")
    assert scene_warnings(load_scene(ROOT / "scenes" / "electrodeformation.toml")) == []  # the paper's 2 V: 0.59 V
    with pytest.raises(SceneError, match=r"electric.field_V_per_m = 3000000.0: induces up to 17.6 V"):
        load_scene(ROOT / "scenes" / "sphere_field.toml", ["electric.field_V_per_m=3e6"])


def test_a_shell_too_big_for_the_memory_is_refused_before_it_is_built_and_the_size_is_said():
    assert_input_error(run(TWEEZERS, "--set", "discretization.ctrl_per_dir=3000", "--out", "/tmp/never_22", timeout=60),
                    "discretization.ctrl_per_dir = 3000", "27000000 shell unknowns", "GB available")
    assert not Path("/tmp/never_22").exists()


def test_the_unknowns_and_estimates_are_printed_before_the_first_solve(tmp_path):
    out = run(TWEEZERS, *SMALL, "--out", str(tmp_path / "tw"))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("[run] shell: up to 192 unknowns; estimated ~") and "s per load step" in lines[0]
    assert lines[1].startswith("[tweezers] p=2 n=8x8 dofs=93")  # the bound 3 n^2 over the reduced count


def test_an_iga_intermediate_radius_inside_the_cell_is_an_input_error():
    assert_input_error(run("scenes/rbc_field_iga.toml", "--set", "field_iga.intermediate_radius_um=3",
                           "--out", "/tmp/never_22b", timeout=300),
                    "field_iga.intermediate_radius_um = 3:", "must lie between the membrane")


def test_a_resume_says_where_it_resumes_and_times_its_own_process(tmp_path):
    import re
    import time

    assert run(TWEEZERS, *SMALL, "--out", str(tmp_path / "a"), "--stop-after", "1", "--quiet").returncode == 0
    t0 = time.perf_counter()
    out = run("--resume", str(tmp_path / "a"))
    wall = time.perf_counter() - t0
    assert out.returncode == 0, out.stderr
    assert f"[run] resuming {tmp_path / 'a'} after step 1 of 2" in out.stdout
    this, total = map(float, re.search(r"done in ([\d.]+) s \(([\d.]+) s with the earlier", out.stdout).groups())
    assert this < wall < total + wall and this < total  # this process's time, not the sum over both sessions


@pytest.mark.parametrize("override, says", [
    ("tweezers.force_pN=200pN", "a number takes no unit here, the key's name gives it: tweezers.force_pN=200"),
    ("electric.frequency_Hz=5e5Hz", "electric.frequency_Hz=5e5"),
])
def test_a_number_with_a_unit_is_told_to_drop_the_unit(override, says):
    from coupling.scene import parse_override

    with pytest.raises(SceneError, match="no unit") as caught:
        parse_override(override)
    assert says in str(caught.value) and "quote" not in str(caught.value)


def test_an_empty_scene_file_says_what_a_scene_needs(tmp_path):
    (tmp_path / "empty.toml").write_text("")
    assert_input_error(run(str(tmp_path / "empty.toml")), "the scene is empty", "[scene]")
    (tmp_path / "nameonly.toml").write_text('[scene]\nname = "x"\n')
    assert_input_error(run(str(tmp_path / "nameonly.toml")), "scene.effects = '(missing)'")


def test_the_jit_compiler_prints_nothing(tmp_path):
    """A cold form cache (its own XDG_CACHE_HOME): dolfinx compiles the forms, and distutils' INFO lines stay off
    stderr (they were eight per run: `running build_ext`, the gcc lines)."""
    out = subprocess.run([sys.executable, "-m", "coupling.run", "scenes/sphere_field.toml", "--set",
                          "field_mesh.element='P1'", "--set", "field_mesh.geometry_order=1", "--set",
                          "field_mesh.membrane_size_um=1.0", "--set", "output.surface_samples_per_element=0",
                          "--out", str(tmp_path / "f"), "--quiet"], capture_output=True, text=True, cwd=ROOT,
                         env=child_env(XDG_CACHE_HOME=str(tmp_path / "cache")), timeout=300)
    assert out.returncode == 0 and out.stderr == "", out.stderr[-2000:]
    assert list((tmp_path / "cache").rglob("*.so"))  # it did compile


@pytest.mark.mpi
def test_bad_input_under_mpirun_with_the_package_environment_is_one_line_and_exit_2(tmp_path):
    from coupling.api import MPI_ENV

    out = subprocess.run(["mpirun", "-n", "2", sys.executable, "-m", "coupling.run", TWEEZERS, "--set",
                          "tweezers.force_pN=-1", "--out", str(tmp_path / "x")], capture_output=True, text=True,
                         cwd=ROOT, env=child_env(**MPI_ENV), timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == ["error: tweezers.force_pN = -1: must be >= 0"]


def test_a_scene_is_found_by_name_from_any_directory(tmp_path):
    out = subprocess.run([sys.executable, "-m", "coupling.run", "optical_tweezers", *SMALL, "--out", "tw", "--quiet"],
                         capture_output=True, text=True, cwd=tmp_path, env=child_env(OPENBLAS_NUM_THREADS="1"),
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "tw" / "results.json").exists()
    assert_input_error(run("no_such_scene"), "scene = 'no_such_scene': no such file (nor a scene of that name in")
