"""The field study (studies.refinement_field): errors as relative L2 norms over the membrane, the reference of the RBC
rows, the goal's ratios, and the quick study: both methods, errors falling under refinement, table, plot, report."""
import csv
import json
import math

import numpy as np
import pytest

from studies.refinement import run_study
from studies.refinement_field import SAMPLES, assign_reference, errors, field_specs
from studies.refinement_summary import field_summary


def _samples(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return {"points": rng.random((n, 3)), "area": rng.random(n) + 0.1,
            "jump": rng.random(n) + 1j * rng.random(n), "traction": rng.random((n, 3)) + [0, 0, 1]}


def test_errors_vanish_against_itself_and_scale_with_a_uniform_relative_change():
    s = _samples()
    assert errors(s["area"], s["jump"], s["traction"], s["jump"], s["traction"]) == \
        {"jump_error": 0.0, "traction_error": 0.0, "force_error": 0.0}
    # (1 + eps) f against f: every relative measure is eps, whatever the weights
    e = errors(s["area"], 1.01 * s["jump"], 0.97 * s["traction"], s["jump"], s["traction"])
    assert e["jump_error"] == pytest.approx(0.01) and e["traction_error"] == pytest.approx(0.03)
    assert e["force_error"] == pytest.approx(0.03)
    # a rotation of the complex jump by a phase is an error |1 - e^(i a)|, not hidden by taking moduli
    assert errors(s["area"], 1j * s["jump"], s["traction"], s["jump"], s["traction"])["jump_error"] == \
        pytest.approx(math.sqrt(2))


def _row(tmp_path, label, path, n_dof, factor, base):
    folder = tmp_path / label
    folder.mkdir()
    np.savez(folder / SAMPLES, points=base["points"], area=base["area"], jump=base["jump"],
             traction=factor * base["traction"])
    method, degree = path.split()
    return {"study": "field", "scene": "rbc", "status": "ok", "label": label, "method": method,
            "field_degree": degree, "field_n_dof": n_dof, "folder": str(folder)}


def test_the_reference_is_the_finest_run_of_the_path_whose_finest_two_differ_least(tmp_path):
    base = _samples()
    rows = [_row(tmp_path, "a1", "fem P2", 100, 1.10, base), _row(tmp_path, "a2", "fem P2", 800, 1.01, base),
            _row(tmp_path, "b1", "iga p=3", 50, 1.05, base), _row(tmp_path, "b2", "iga p=3", 400, 1.001, base)]
    assert assign_reference(rows) == "b2"  # 0.049 apart against 0.089
    by = {r["label"]: r for r in rows}
    assert by["b2"]["traction_error"] == 0.0 and {r["reference"] for r in rows} == {"b2"}
    for label, factor in (("a1", 1.10), ("a2", 1.01), ("b1", 1.05)):
        assert by[label]["traction_error"] == pytest.approx(abs(factor / 1.001 - 1))
        assert by[label]["jump_error"] == 0.0  # the jumps were left equal


def _summary_row(label, method, degree, n_dof, wall, traction, h=math.nan):
    return {"study": "field", "scene": "rbc", "status": "ok", "label": label, "method": method,
            "field_degree": degree, "field_n_dof": n_dof, "wall_s": 2 * wall, "cpu_s": wall, "field_s": wall,
            "membrane_size_um": h,
            "jump_error": traction / 10, "traction_error": traction, "force_error": traction / 10,
            "reference": "ref"}


def test_goal_compares_the_fem_p2_default_with_the_iga_runs_that_reach_its_traction_error():
    rows = [_summary_row("fem", "fem", "P2", 10000, 4.0, 0.01, h=0.4),
            _summary_row("fem_fine", "fem", "P2", 30000, 9.0, 0.004, h=0.3),
            _summary_row("iga_coarse", "iga", "p=3", 500, 0.5, 0.03),
            _summary_row("iga_mid", "iga", "p=3", 1000, 2.0, 0.008),
            _summary_row("iga_p4", "iga", "p=4", 2000, 1.0, 0.002),
            _summary_row("ref", "iga", "p=4", 9000, 8.0, 0.0)]
    s = field_summary(rows)["rbc"]
    goal = s["goal"]
    assert goal["fem"]["label"] == "fem" and goal["iga_fewest_unknowns"]["label"] == "iga_mid"
    assert goal["iga_fastest"]["label"] == "iga_p4"
    assert goal["unknowns_ratio"] == pytest.approx(0.1) and goal["cpu_ratio"] == pytest.approx(0.25)
    # the reference's own error is its path's last change: the traction error of the row before it
    assert s["reference_error"]["traction_error"] == 0.002
    level = s["levels"]["traction_error 0.01"]
    assert level["resolvable"] and level["by_group"]["iga"]["label"] == "iga_p4"  # the reference is not a candidate
    assert level["by_group"]["fem"]["label"] == "fem"


@pytest.fixture(scope="module")
def quick_field(tmp_path_factory):
    out = tmp_path_factory.mktemp("field_study")
    run_study(out, quick=True, only=("field",), log=lambda line: None)
    return out


def test_quick_field_study_has_both_methods_with_errors_falling_under_refinement(quick_field):
    data = json.loads((quick_field / "study.json").read_text())
    rows = data["runs"]
    assert [r["label"] for r in rows] == [s.label for s in field_specs(True)]
    assert {r["status"] for r in rows} == {"ok"} and {r["method"] for r in rows} == {"iga", "fem"}
    for method in ("iga", "fem"):
        path = sorted((r for r in rows if r["method"] == method), key=lambda r: r["refinement"])
        assert len(path) >= 2 and path[0]["field_n_dof"] < path[-1]["field_n_dof"]
        # the norms fall; the force, an integral, can be closer at a coarse level by cancellation (FEM P2 at
        # h = 1.5 um: 9e-5, at 1 um: 1.3e-3)
        for key in ("jump_error", "traction_error"):
            assert path[-1][key] < path[0][key], (method, key)
        for r in path:  # against the exact sphere, the parts inside the run's wall time
            assert r["reference"] == "exact" and 0 < r["traction_error"] < 1
            assert 0 < r["mesh_s"] + r["solve_s"] + r["traction_s"] <= r["wall_s"] and r["cpu_s"] > 0
    with (quick_field / "study.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)
    assert data["summary"]["field"]["sphere"]["goal"] is None  # the quick rows have no P2 run


def test_quick_field_study_report_links_its_plot(quick_field):
    report = (quick_field / "report.md").read_text()
    assert "## 4. The field alone" in report and "(field_sphere.png)" in report
    assert (quick_field / "field_sphere.png").stat().st_size > 5000


def test_a_field_run_that_cannot_be_built_is_a_failed_row(tmp_path):
    # an intermediate sphere inside the membrane (R = 1 um < 3.91 um) leaves no fluid patch to build
    from studies.refinement_field import run_field_spec
    from studies.refinement_runs import RunSpec

    spec = RunSpec("field", "inside", "sphere_field_iga.toml", ("field_iga.intermediate_radius_um=1.0",))
    row = run_field_spec(spec, tmp_path / "run")
    assert row["status"] == "failed" and "intermediate radius 1" in row["message"]
    assert math.isnan(row["traction_error"]) and math.isnan(row["field_n_dof"]) and row["wall_s"] >= 0
    assert not (tmp_path / "run" / SAMPLES).exists()
