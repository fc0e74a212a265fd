"""The tweezers scene end to end: outputs on disk, physics direction, and no field libraries imported."""
import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "optical_tweezers.toml"
# uniform knots: the scene's grading is tuned for its p = 3, 10 x 10 net, and on p = 2, 8 x 8 it would leave the
# meridian fitted to 0.31 um, which membrane_patch refuses
SMALL = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
         "--set", "discretization.grading_ratio=1", "--set", "tweezers.steps=3", "--set", "tweezers.force_pN=60"]
FIELD_MODULES = ("gmsh", "dolfinx", "ufl", "basix", "petsc4py", "mpi4py", "meshes", "field_fem")


def test_tweezers_run_writes_outputs_and_imports_no_field_library(tmp_path):
    code = ("import sys; from coupling.run import main; rc = main(sys.argv[1:]); "
            f"print([m for m in {FIELD_MODULES!r} if m in sys.modules]); sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(SCENE), *SMALL, "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"

    results = json.loads((tmp_path / "results.json").read_text())
    assert results["scene"]["tweezers"]["force_pN"] == 60
    assert set(results["mechanics"]) >= {"degree", "ctrl_per_dir", "n_ctrl", "n_dof"}
    assert results["mechanics"]["n_ctrl"] == 64 and results["wall_s"] > 0
    assert results["mechanics"]["method"] == "iga"
    steps = results["steps"]
    assert [s["load"] for s in steps] == [20.0, 40.0, 60.0]
    for s in steps:
        assert {"load", "axial_um", "transverse_um", "polar_um", "newton_iterations", "wall_s"} <= set(s)
    # pulling along z lengthens the axial diameter and narrows the cell across the pull
    axial = [s["axial_um"] for s in steps]
    transverse = [s["transverse_um"] for s in steps]
    assert 2 * 3.91 < axial[0] < axial[1] < axial[2]
    assert transverse[0] > transverse[1] > transverse[2]
    with (tmp_path / "history.csv").open() as fh:  # the rest state (step 0) and the three steps
        assert [float(r["load"]) for r in csv.DictReader(fh)] == [0.0, 20.0, 40.0, 60.0]
    assert (tmp_path / "diameters.png").stat().st_size > 1000
    assert (tmp_path / "cell.pvd").exists() and len(list((tmp_path / "surfaces").glob("cell_*.vtu"))) == 4


def test_mirrored_surface_is_closed_and_outward(tmp_path):
    """The whole-cell surface written for ParaView encloses 8x the octant volume with outward normals."""
    import numpy as np

    from coupling.outputs import mirrored_cell_surface
    from shell_iga.geometry import enclosed_volume, sphere_octant

    surface = sphere_octant(2.0, 2, 6)
    t = np.linspace(0, 1, 61)
    u, v = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
    pts, tri, _ = mirrored_cell_surface(surface.evaluate(u, v).reshape(61, 61, 3))
    a, b, c = (pts[tri[:, k]] for k in range(3))
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6  # divergence theorem over the triangles
    assert abs(volume - 8 * enclosed_volume(surface)) < 2e-3 * volume
