"""The staggered electro-mechanical scheme on a coarse discretisation: under `mpirun -n 2` it converges and moves the
cell the way a positive dielectrophoretic field does; a stopped run resumed with --resume ends bit for bit where an
uninterrupted run ends (on one rank, where the chain is deterministic)."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "electrodeformation.toml"
COARSE = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
          "--set", "electric.steps=2", "--set", "electric.voltage_V=1.2",
          "--set", "field_mesh.element='P1'", "--set", "field_mesh.geometry_order=1",
          "--set", "field_mesh.membrane_size_um=0.8", "--set", "field_mesh.max_size_um=5.0", "--quiet"]
# The one-rank runs compare two field meshes, so they use curved P2, whose error at 0.8 um is small enough to see
# the difference between meshes rather than that of P1 (the moved and remeshed forces differ 1.8 % with P1).
SERIAL = COARSE + ["--set", "field_mesh.element='P2'", "--set", "field_mesh.geometry_order=2"]
# One hash seed for every child: two uninterrupted one-rank runs of the remeshing case with different seeds end
# 4e-15 apart (measured: 9.57500129483661 against ...646 um; the field solve, the shell and its softest mode alone
# repeat bit for bit across seeds), and the resume test below asks for bits.
ENV = child_env(OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")


def coupled(*args, ranks=2):
    command = [sys.executable, "-m", "coupling.run", *args]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks)] + command
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return out


def steps(folder):
    return json.loads((Path(folder) / "results.json").read_text())["steps"]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("full")
    coupled(str(SCENE), *COARSE, "--out", str(folder))
    return folder


@pytest.mark.mpi
def test_two_step_coupled_run_converges_and_stretches_along_the_field(full_run):
    s = steps(full_run)
    assert [x["load"] for x in s] == [0.6, 1.2]
    for x in s:  # a step is on disk only once its fixed point converged; substeps may add iterations
        assert x["fixed_point_iterations"] >= 1
        assert x["fixed_point_criterion"] == "control_net" and x["fixed_point_changes"][-1] < 1e-3
        assert np.isfinite([x["axial_um"], x["transverse_um"], x["polar_um"], x["force_z_half_pN"]]).all()
    # positive DEP pulls the cell apart along z: axial grows, the cross-section shrinks, the pull grows with V^2
    assert 2 * 3.91 < s[0]["axial_um"] < s[1]["axial_um"]
    assert s[0]["transverse_um"] > s[1]["transverse_um"] and s[1]["transverse_um"] < 2 * 3.91
    assert s[1]["polar_um"] < s[0]["polar_um"]
    assert 0 < s[0]["force_z_half_pN"] < s[1]["force_z_half_pN"]
    folder = Path(full_run)
    for name in ("membrane_001.csv", "membrane_002.csv", "potential_002.vtu", "cell.pvd", "diameters.png",
                 "history.csv"):
        assert (folder / name).exists(), name
    header = (folder / "membrane_002.csv").read_text().splitlines()[0]
    assert header == "x_um,y_um,z_um,nx,ny,nz,jump_re_V,jump_im_V,fx_Pa,fy_Pa,fz_Pa"
    results = json.loads((folder / "results.json").read_text())
    assert set(results["field"]) >= {"element", "n_dof", "n_cells", "mesh_s", "solve_s"}
    # every fixed-point iteration and spring probe solves the field on one mesh, made by gmsh or moved: a step's
    # own counts
    for x in s:
        assert x["gmsh_meshes"] + x["moved_meshes"] == x["fixed_point_iterations"] + x["spring_probes"]
    assert results["timings"]["moved_meshes"] == sum(x["moved_meshes"] for x in s)
    assert results["rest"]["load"] == 0.0 and results["rest"]["force_z_half_pN"] == 0.0
    assert results["remaining_steps"] == 0


@pytest.fixture(scope="module")
def serial_full_runs(tmp_path_factory):
    """Uninterrupted one-rank runs, by field mesh motion."""
    folder = tmp_path_factory.mktemp("serial")
    for motion in ("remesh", "move"):
        coupled(str(SCENE), *SERIAL, "--set", f"field_mesh.motion={motion}", "--out", str(folder / motion), ranks=1)
    return folder


@pytest.mark.parametrize("motion", ["remesh", "move"])
def test_resumed_run_ends_where_the_uninterrupted_run_ends(serial_full_runs, tmp_path, motion):
    # On one rank the whole chain (gmsh, dolfinx, the shell) is deterministic, so the resumed run must end on the
    # uninterrupted run's state bit for bit: a moving mesh is rebuilt on resume from the control net it was made on,
    # and IQN-ILS's reused secants and the predictor's previous state travel in state.npz too.
    part = tmp_path / "part"
    coupled(str(SCENE), *SERIAL, "--set", f"field_mesh.motion={motion}", "--out", str(part), "--stop-after", "1",
            ranks=1)
    stopped = steps(part)
    assert len(stopped) == 1
    coupled("--resume", str(part), "--quiet", ranks=1)
    resumed, uninterrupted = steps(part), steps(serial_full_runs / motion)
    assert [x["load"] for x in resumed] == [x["load"] for x in uninterrupted]
    for key in ("axial_um", "transverse_um", "polar_um", "force_z_half_pN", "fixed_point_changes"):
        assert resumed[-1][key] == uninterrupted[-1][key]
    # and the folder reads as the uninterrupted one's, seconds apart: each step's own meshes (the mesh the resume
    # rebuilds to move belongs to no step), the run's totals, the rest state in history.csv and cell.pvd
    full = serial_full_runs / motion
    assert untimed(json.loads((part / "results.json").read_text())) == \
        untimed(json.loads((full / "results.json").read_text()))
    assert untimed_history(part) == untimed_history(full)
    assert (part / "cell.pvd").read_text() == (full / "cell.pvd").read_text()


def test_a_resumed_step_on_a_moved_mesh_warm_starts_as_the_uninterrupted_one(tmp_path):
    # The first field solve of a step on a moved mesh starts from the last potential (coupling.fields.fem.
    # WARM_STEP_START): state.npz carries it, so a run resumed before such a step repeats the uninterrupted one bit
    # for bit, GMRES iterations included. In 4 steps to 1.2 V the fourth moves the third's mesh; in the 2-step
    # runs above each step meshes afresh, where nothing is carried.
    sets = SERIAL + ["--set", "electric.steps=4", "--set", "field_mesh.motion=move"]
    coupled(str(SCENE), *sets, "--out", str(tmp_path / "full"), ranks=1)
    coupled(str(SCENE), *sets, "--out", str(tmp_path / "part"), "--stop-after", "3", ranks=1)
    coupled("--resume", str(tmp_path / "part"), "--quiet", ranks=1)
    full, part = steps(tmp_path / "full"), steps(tmp_path / "part")
    assert len(full) == 4 and full[3]["gmsh_meshes"] == 0 and full[3]["moved_meshes"] > 0
    assert untimed(part) == untimed(full)


def untimed(obj):
    """obj without its seconds (every key ending in _s)."""
    if isinstance(obj, dict):
        return {k: untimed(v) for k, v in obj.items() if not k.endswith("_s")}
    if isinstance(obj, list):
        return [untimed(v) for v in obj]
    return obj


def untimed_history(folder):
    with (Path(folder) / "history.csv").open() as fh:
        return [untimed(row) for row in csv.DictReader(fh)]


def test_moving_the_field_mesh_replaces_gmsh_and_agrees_with_remeshing(serial_full_runs):
    """The moved mesh gives the remeshed run's cell to discretisation error (where the field mesh's nodes sit):
    measured here 2.4e-4 in the axial diameter and 7.5e-4 in the force (P2, 0.8 um), 1e-4 over the default run."""
    remesh, move = (steps(serial_full_runs / m) for m in ("remesh", "move"))
    assert remesh[-1]["moved_meshes"] == remesh[-1]["spring_probes"]  # a probe moves the step's mesh, never gmsh
    assert move[-1]["moved_meshes"] >= 2 and move[-1]["gmsh_meshes"] < remesh[-1]["gmsh_meshes"]
    for key in ("axial_um", "transverse_um", "polar_um", "force_z_half_pN"):
        assert move[-1][key] == pytest.approx(remesh[-1][key], rel=5e-3), key


@pytest.mark.mpi
def test_the_same_run_twice_is_the_same_run(full_run, tmp_path):
    # One smooth map per voltage step (the mesh is replaced only at a step's start, from the converged state;
    # tractions through fixed anchors, no search) and gmsh fed a net rounded to 1e-3 um: two 2-rank runs take the
    # same path to the same state, and one rank agrees with two to the Krylov solver's tolerance.
    again = tmp_path / "again"
    coupled(str(SCENE), *COARSE, "--out", str(again))
    serial = tmp_path / "serial"
    coupled(str(SCENE), *COARSE, "--out", str(serial), ranks=1)
    first, second, one = steps(full_run), steps(again), steps(serial)
    assert [x["fixed_point_iterations"] for x in first] == [x["fixed_point_iterations"] for x in second]
    for key in ("axial_um", "transverse_um", "polar_um", "force_z_half_pN"):
        assert second[-1][key] == pytest.approx(first[-1][key], rel=1e-8, abs=0), key
        assert one[-1][key] == pytest.approx(first[-1][key], rel=1e-6, abs=0), key
