"""benchmarks.tweezers_grid on its cheapest row (rigid, p = 2, 7 x 7 on the bead-axis patch): a run cut by the time
limit is a failed row saying so, --rerun-failed runs it again to 200 pN, and a finished row is not run again; and
docs/bead_contact/plot.py, which draws the grid."""
import json
from pathlib import Path

from benchmarks.tweezers_grid import main

R_UM = 3.91  # scenes/optical_tweezers.toml geometry.radius_um
HINGED_CONVERGED_UM = 14.8322422  # docs/bead_contact.md section 2d


def test_a_cut_row_is_recorded_rerun_and_then_kept(tmp_path):
    out = tmp_path / "grid.json"
    row = ["--contacts", "rigid", "--degrees", "2", "--ctrl", "7"]
    # the whole run takes 3-6 s; cut at 0.3 s it keeps what converged before the SIGTERM (0 or 50 pN seen)
    main(row + ["--timeout", "0.3", "--out", str(out)])
    cut, = json.loads(out.read_text())["runs"]
    assert cut["status"] == "failed" and cut["message"] == "timeout after 0.3 s" and cut["reached_pN"] < 200.0

    main(row + ["--timeout", "300", "--rerun-failed", "--out", str(out)])
    done, = json.loads(out.read_text())["runs"]
    assert done["status"] == "ok" and done["reached_pN"] == 200.0 and done["message"] == ""
    assert done["newton_iterations"] >= done["steps_done"] == 16  # at least one iteration per load step
    assert 0.0 < done["cpu_s"] and done["n_dof"] > 0
    # pulled along z it lengthens and narrows; the clamped glued edge, a conforming constraint of the hinged
    # contact's admissible set, stays below the hinged contact's converged diameter (section 2c's energy bound)
    assert 2 * R_UM < done["axial_um"] < HINGED_CONVERGED_UM
    assert done["transverse_um"] < 2 * R_UM

    main(row + ["--timeout", "300", "--out", str(out)])  # resumed: the finished row is kept as it was
    assert json.loads(out.read_text())["runs"] == [done]


def test_fig4_draws_every_net_of_the_grid_and_the_last_run_of_each(tmp_path):
    """docs/bead_contact/plot.py: a rerun's row replaces the failed one, a net that never reached 200 pN is not
    drawn; on the stored grid every net of both glued contacts is drawn (all 24 reached 200 pN, section 2g)."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "docs" / "bead_contact" / "plot.py"
    spec = importlib.util.spec_from_file_location("bead_contact_plot", path)
    plot = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plot)
    rows = [{"degree": 3, "ctrl_per_dir": 10, "status": "failed", "axial_um": 1.0},
            {"degree": 3, "ctrl_per_dir": 7, "status": "ok", "axial_um": 14.1},
            {"degree": 3, "ctrl_per_dir": 10, "status": "ok", "axial_um": 14.7},
            {"degree": 3, "ctrl_per_dir": 14, "status": "failed", "axial_um": 2.0},
            {"degree": 2, "ctrl_per_dir": 7, "status": "ok", "axial_um": 13.8}]
    assert plot.curve(rows, 3) == ([7, 10], [14.1, 14.7])
    grid = json.loads((path.parent / "tweezers_grid.json").read_text())["runs"]
    for contact in ("rigid", "hinged"):
        on_axis = [r for r in grid if r["contact"] == contact and r["knots"] == "bead_axis"]
        for p in (2, 3, 4, 5):
            assert plot.curve(on_axis, p)[0] == [7, 10, 14, 20, 28, 40]
    plot.main(png=tmp_path / "fig4.png")
    assert (tmp_path / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
