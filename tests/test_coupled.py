"""The staggered electro-mechanical scheme under `mpirun -n 2` on a coarse discretisation: it converges, it moves the
cell the way a positive dielectrophoretic field does, and a stopped run resumed with --resume ends where an
uninterrupted run ends."""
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
ENV = child_env(OPENBLAS_NUM_THREADS="1")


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
        assert x["fixed_point_criterion"] in ("control_net", "observables")
        if x["fixed_point_criterion"] == "control_net":
            assert x["fixed_point_changes"][-1] < 1e-3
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


@pytest.mark.mpi
def test_resumed_run_ends_where_the_uninterrupted_run_ends(full_run, tmp_path):
    coupled(str(SCENE), *COARSE, "--out", str(tmp_path), "--stop-after", "1")
    stopped = steps(tmp_path)
    assert len(stopped) == 1
    coupled("--resume", str(tmp_path), "--quiet")
    resumed, full = steps(tmp_path), steps(full_run)
    assert [x["load"] for x in resumed] == [x["load"] for x in full]
    # Both runs stop their fixed points at the 1e-3 tolerance, on meshes rebuilt at every iteration. Remeshing is
    # discontinuous in its input, and on this coarse P1 field it moves the half-cell force by about 1e-3 from one
    # mesh to the next, so two runs agree to a few times that, not to round-off. The polar diameter is left out: it
    # is set by the softest shell mode, at the collapsed pole, which amplifies that noise (see the README).
    for key in ("axial_um", "transverse_um", "force_z_half_pN"):
        assert resumed[-1][key] == pytest.approx(full[-1][key], rel=5e-3)
    assert resumed[0] == stopped[0]  # the converged step on disk is kept, not recomputed
