"""discretization.method = "fem": the scene keys, and the tweezers scene end to end on the triangle shell."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coupling.scene import FEM_EDGE, SceneError, load_scene, resolve

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "optical_tweezers.toml"
FEM = ["discretization.method=fem", "discretization.fem_elements_per_edge=8"]
FIELD_MODULES = ("gmsh", "dolfinx", "ufl", "basix", "petsc4py", "mpi4py", "meshes", "field_fem")


def test_fem_key_defaults_under_fem_and_is_refused_under_iga():
    s = load_scene(SCENE, ["discretization.method=fem"])
    assert s["discretization"]["fem_elements_per_edge"] == FEM_EDGE
    assert resolve(s) == s
    assert load_scene(SCENE)["discretization"]["method"] == "iga"
    assert s["discretization"]["fem_tip_grading"] == 1.0
    with pytest.raises(SceneError, match=r"discretization\.fem_elements_per_edge = 8: read only by"):
        load_scene(SCENE, ["discretization.fem_elements_per_edge=8"])
    with pytest.raises(SceneError, match=r"discretization\.fem_tip_grading = 4: read only by"):
        load_scene(SCENE, ["discretization.fem_tip_grading=4"])


@pytest.mark.parametrize("override, key", [
    ("discretization.method='fe'", "discretization.method"),
    ("discretization.fem_elements_per_edge=1", "discretization.fem_elements_per_edge"),
    ("discretization.fem_elements_per_edge=8.5", "discretization.fem_elements_per_edge"),
    ("discretization.fem_tip_grading=0.5", "discretization.fem_tip_grading"),
])
def test_bad_fem_input_names_the_key(override, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(SCENE, ["discretization.method=fem", override])


def test_the_field_around_a_fixed_membrane_refuses_the_fem_shell():
    # the coupled run takes the triangle shell (tests/test_coupled_fem_shell.py); the field alone meshes the patch
    with pytest.raises(SceneError, match=r"discretization\.method = 'fem'"):
        load_scene(ROOT / "scenes" / "rbc_field.toml", ["discretization.method=fem"])


def test_fem_tweezers_run_writes_the_outputs_and_agrees_with_the_model(tmp_path):
    code = ("import sys; from coupling.run import main; rc = main(sys.argv[1:]); "
            f"print([m for m in {FIELD_MODULES!r} if m in sys.modules]); sys.exit(rc)")
    sets = [a for s in FEM + ["tweezers.steps=3", "tweezers.force_pN=60"] for a in ("--set", s)]
    out = subprocess.run([sys.executable, "-c", code, str(SCENE), *sets, "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    results = json.loads((tmp_path / "results.json").read_text())
    mech = results["mechanics"]
    assert mech["method"] == "fem" and mech["n_nodes"] == 45 and mech["n_triangles"] == 64
    steps = results["steps"]
    assert [s["load"] for s in steps] == [20.0, 40.0, 60.0]
    axial = [s["axial_um"] for s in steps]
    transverse = [s["transverse_um"] for s in steps]
    assert 2 * 3.91 < axial[0] < axial[1] < axial[2]
    assert transverse[0] > transverse[1] > transverse[2]
    with (tmp_path / "history.csv").open() as fh:
        assert [float(r["load"]) for r in csv.DictReader(fh)] == [0.0, 20.0, 40.0, 60.0]
    surfaces = sorted((tmp_path / "surfaces").glob("cell_*.vtu"))
    assert (tmp_path / "cell.pvd").exists() and len(surfaces) == 4

    # the same solve in process: the scene's load model and solver give the run's diameter
    from shell_fem.model import tweezers_model
    from shell_iga.constitutive import PARAMETER_SETS
    from shell_iga.newton import NewtonOptions, follow_load_path

    model = tweezers_model(8, "rbc", 3.91, PARAMETER_SETS["set1"])
    result = follow_load_path(model, np.zeros(model.n_dof), [20.0, 40.0, 60.0],
                              options=NewtonOptions(residual_rtol=1e-8, increment_rtol=1e-8))
    assert model.diameters(result[-1][1]).axial == pytest.approx(axial[-1], rel=1e-9)
    # the whole cell written for ParaView: the octant's 64 triangles mirrored into the eight octants
    assert b'NumberOfCells="512"' in surfaces[-1].read_bytes()


def test_benchmark_analysis_recovers_a_known_rate_and_the_cheapest_run():
    from benchmarks.fem_tweezers import IGA_CONVERGED, analyse

    ref = IGA_CONVERGED[0]
    fem = [{"n": n, "status": "ok", "axial_um": ref - 5.0 / n ** 1.5, "cpu_s": float(n)} for n in (8, 16, 32, 64)]
    for r in fem:
        r["error_vs_iga"] = r["axial_um"] / ref - 1.0
    iga = [{"net": "a", "status": "ok", "axial_um": ref, "error_vs_iga": 0.0, "cpu_s": 1.0}]
    result = analyse(fem, iga)
    assert [p["rate"] for p in result["fem_rates_vs_iga"]] == pytest.approx([1.5] * 3, rel=1e-12)
    assert result["fem_rate_finest_levels"] == pytest.approx(1.5, rel=1e-12)
    assert result["fem_richardson"]["value"] == pytest.approx(ref, rel=1e-12)
    # 5 / 16^1.5 = 0.078 um is the first error below 1 % of 17.081 um
    assert result["cheapest_within_1pc"]["fem"]["n"] == 16 and result["cheapest_within_1pc"]["iga"]["net"] == "a"
