"""The refinement study: Richardson extrapolation on exact power laws, failures recorded as rows, the quick study's
table, plots and report."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studies.refinement import run_study, study_table
from studies.extrapolation import cheapest, extrapolate
from studies.refinement_runs import RunSpec, run_coupled, run_mechanics
from studies.refinement_summary import refinement_path
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
PAPER_AXIAL_200PN = 15.894


@pytest.mark.parametrize("rate", [1.0, 2.5, 4.0])
@pytest.mark.parametrize("n", [(10, 14, 20), (7, 10, 14, 20, 28), (12, 17, 24)])
def test_richardson_recovers_the_limit_and_rate_of_an_exact_power_law(rate, n):
    a, b = 15.894, -40.0
    u = [a + b * k ** -rate for k in n]
    e = extrapolate(n, u)
    assert e.method.startswith("Richardson")
    assert e.value == pytest.approx(a, abs=1e-9)
    assert e.rate == pytest.approx(rate, rel=1e-8)
    assert e.error == pytest.approx(abs(b) * n[-1] ** -rate, rel=1e-8)  # the correction to the finest value
    assert e.n_used == tuple(float(k) for k in n[-3:])


def test_richardson_ignores_the_order_of_the_runs():
    n = np.array([20, 7, 14, 10])
    e = extrapolate(n, 3.0 + 2.0 / n ** 2)
    assert e.value == pytest.approx(3.0, abs=1e-10) and e.rate == pytest.approx(2.0)


def test_an_oscillating_sequence_gives_its_finest_value_and_last_change():
    e = extrapolate([7, 10, 14], [1.0, 1.2, 1.1])
    assert e.value == 1.1 and e.error == pytest.approx(0.1) and e.rate is None and "not monotone" in e.method


def test_two_runs_give_the_finest_value_and_one_run_no_error_estimate():
    two = extrapolate([12, 24], [11.0, 11.5])
    assert (two.value, two.error) == (11.5, 0.5)
    assert math.isnan(extrapolate([24], [11.5]).error)


def test_duplicate_levels_and_no_finite_value_are_rejected():
    with pytest.raises(ValueError, match="distinct"):
        extrapolate([10, 10, 14], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="no finite value"):
        extrapolate([10, 14], [float("nan")] * 2)


def test_cheapest_is_the_fastest_run_within_the_level():
    rows = [{"status": "ok", "axial_um": 10.5, "wall_s": 1.0},   # 5 %: too far
            {"status": "ok", "axial_um": 10.05, "wall_s": 3.0},  # 0.5 %
            {"status": "ok", "axial_um": 10.001, "wall_s": 9.0},  # 0.01 %
            {"status": "failed", "axial_um": 10.0, "wall_s": 0.1}]
    assert cheapest(rows, 10.0, 0.01)["wall_s"] == 3.0
    assert cheapest(rows, 10.0, 0.001)["wall_s"] == 9.0
    assert cheapest(rows, 10.0, 1e-6) is None


def test_a_run_that_cannot_reach_its_load_is_a_failed_row(tmp_path):
    spec = RunSpec("tweezers", "no_newton", "optical_tweezers.toml",
                   ("discretization.degree=2", "discretization.ctrl_per_dir=6", "discretization.grading_ratio=1",
                    "tweezers.steps=1", "solver.max_iterations=1", "solver.max_cuts=0"))
    row = run_mechanics(spec, tmp_path / "run")
    assert row["status"] == "failed" and "RunFailed" in row["message"]
    assert math.isnan(row["axial_um"]) and row["wall_s"] > 0 and row["steps_done"] == 0


@pytest.mark.mpi
def test_a_coupled_run_over_its_time_limit_is_a_failed_row(tmp_path):
    spec = RunSpec("electro", "too_slow", "electrodeformation.toml",
                   ("discretization.degree=2", "discretization.ctrl_per_dir=6", "electric.steps=1"))
    row = run_coupled(spec, tmp_path / "run", timeout_s=2.0)
    assert row["status"] == "failed" and row["message"] == "timeout after 2 s"
    assert 2.0 <= row["wall_s"] < 30.0 and math.isnan(row["axial_um"])
    assert math.isnan(row["cpu_s"])  # the killed ranks are never reaped: no CPU figure rather than a wrong one


@pytest.fixture(scope="module")
def quick_tweezers(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    done = subprocess.run([sys.executable, "-m", "studies.refinement", "--quick", "--only", "tweezers", "--out", str(out)],
                          cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr
    return out


def test_quick_tweezers_study_writes_a_finite_table(quick_tweezers):
    with (quick_tweezers / "study.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # uniform and graded knots, each at every degree and size but p = 2, 7 x 7 graded (its fit is refused), and the
    # FEM shell's three meshes (test_quick_tweezers_study_has_fem_rows)
    assert len(rows) == 14 and {r["status"] for r in rows} == {"ok"}
    rows = [r for r in rows if r["method"] != "fem"]
    assert len(rows) == 11
    assert {(int(r["degree"]), int(r["ctrl_per_dir"]), float(r["grading_ratio"]) > 1) for r in rows} == \
        {(p, n, graded) for p in (2, 3) for n in (7, 10, 14) for graded in (False, True)} - {(2, 7, True)}
    for r in rows:
        assert all(math.isfinite(float(r[k])) and float(r[k]) > 0 for k in ("axial_um", "wall_s", "cpu_s"))
        assert float(r["load"]) == float(r["target_load"]) == 200.0
        # 3 unknowns per control point, fewer after the symmetry planes' constraints
        assert int(r["shell_n_dof"]) < 3 * int(r["n_ctrl"]) == 3 * int(r["ctrl_per_dir"]) ** 2
    data = json.loads((quick_tweezers / "study.json").read_text())
    assert data["quick"] is True and len(data["runs"]) == 14


def test_quick_tweezers_study_has_fem_rows(quick_tweezers):
    """Fig. 4's other curve: the FEM shell's meshes as rows of the same table, judged against the IGA reference."""
    data = json.loads((quick_tweezers / "study.json").read_text())
    fem = sorted((r for r in data["runs"] if r.get("method") == "fem"), key=lambda r: r["refinement"])
    assert [r["refinement"] for r in fem] == [4, 8, 16] and {r["status"] for r in fem} == {"ok"}
    summary = data["summary"]["tweezers"]
    for r in fem:
        n = r["refinement"]
        assert r["n_ctrl"] == (n + 1) * (n + 2) // 2  # nodes of the barycentric grid on the octant
        assert r["degree"] == 1 and r["shell_n_dof"] < 3 * r["n_ctrl"]  # the symmetry planes hold some components
        assert r["load"] == 200.0 and r["cpu_s"] > 0
        assert summary["rel_errors"][r["label"]] == pytest.approx(
            abs(r["axial_um"] - summary["reference"]["value"]) / summary["reference"]["value"])
    # the same experiment on another discretisation: the finest quick mesh lies near the IGA reference
    assert abs(fem[-1]["axial_um"] / summary["reference"]["value"] - 1) < 0.03
    assert summary["reference_path"] != "FEM (BST)" and summary["fits"]["FEM (BST)"]["n_used"] == [4.0, 8.0, 16.0]
    assert summary["rates"]["FEM (BST)"]["levels"] == [4, 8, 16]
    report = (quick_tweezers / "report.md").read_text()
    assert all(f"| FEM (BST) | {n} |" in report for n in (4, 8, 16))
    assert "The cost per accuracy level for each method" in report and "**Beside the paper.**" in report


def test_rates_of_exact_power_laws():
    from studies.refinement_summary import h_rates, tail_rate

    n = [8, 12, 16, 24, 32]
    for rate in (1.0, 2.0):
        errors = [3.0 * k ** -rate for k in n]
        assert h_rates(n, errors) == pytest.approx([rate] * 4, rel=1e-12)
        assert tail_rate(n, errors) == pytest.approx(rate, rel=1e-12)
    assert h_rates([8, 16], [0.1, 0.0]) == [None]  # a sequence crossing its reference has no order there


def test_fem_rows_of_a_synthetic_first_order_sequence_are_analysed_against_the_iga_reference(tmp_path):
    """FEM limit a + 0.01 at order 1, IGA limit a at order 2; the FEM fit's own error estimate is the smaller, yet
    the reference is the IGA's: both methods are judged against one value."""
    from studies.refinement_report import write_report
    from studies.refinement_summary import FEM_PATH, tweezers_summary

    a = 17.0

    def row(label, axial, dof, cpu, **kw):
        return {"study": "tweezers", "label": label, "status": "ok", "axial_um": axial, "shell_n_dof": dof,
                "cpu_s": cpu, "wall_s": 2 * cpu, "target_load": 200.0, "load_avg": 1.0, **kw}

    iga = [row(f"p3n{n}", a + 2.0 / n ** 2, 3 * n * n, n / 10, degree=3, ctrl_per_dir=n, grading_ratio=1.0,
               n_ctrl=n * n) for n in (10, 14, 20)]
    fem = [row(f"fem{n}", a + 0.01 + 0.5 / n, 3 * (n + 1) * (n + 2) // 2, n / 20, degree=1, ctrl_per_dir=math.nan,
               grading_ratio=1.0, n_ctrl=(n + 1) * (n + 2) // 2, method="fem", refinement=n)
           for n in (8, 16, 32, 64, 128)]
    s = tweezers_summary(iga + fem)
    assert s["fits"][FEM_PATH]["error"] < s["fits"]["p=3"]["error"]
    assert s["reference_path"] == "p=3" and s["reference"]["value"] == pytest.approx(a, abs=1e-10)
    assert s["fits"][FEM_PATH]["value"] == pytest.approx(a + 0.01, abs=1e-10)
    assert s["fits"][FEM_PATH]["rate"] == pytest.approx(1.0, rel=1e-8)
    assert s["rates"][FEM_PATH]["levels"] == [8, 16, 32, 64, 128]
    for r in fem:
        assert s["rel_errors"][r["label"]] == pytest.approx((0.01 + 0.5 / r["refinement"]) / a)
    # 0.1 %: FEM errors 0.01 + 0.5 / n are below 0.017 from n = 128 on only, IGA's 2 / n^2 from n = 14 on
    level = s["methods"]["0.001"]
    assert (level["IGA"]["label"], level["FEM"]["label"]) == ("p3n14", "fem128")
    assert level["fem_over_iga"]["shell_n_dof"] == pytest.approx(fem[-1]["shell_n_dof"] / iga[1]["shell_n_dof"])
    assert level["fem_over_iga"]["cpu_s"] == pytest.approx(fem[-1]["cpu_s"] / iga[1]["cpu_s"])
    assert s["methods"]["0.01"]["FEM"]["label"] == "fem8"  # every FEM run within 1 %: the cheapest
    assert s["levels"]["0.001"]["by_group"][FEM_PATH]["label"] == "fem128"
    write_report(tmp_path, iga + fem, {"tweezers": s, "electro": None, "sets": None, "field": None}, False)
    report = (tmp_path / "report.md").read_text()
    assert "| FEM (BST) | 128 | 8385 | 91.6 |" in report
    assert "`p3n14`: N = 196, 588 unknowns" in report and "`fem128`: N = 8385, 25155 unknowns" in report
    # FEM order 1 against the only IGA path's 2; cheaper at the coarse levels, dearer at 0.1 %
    assert "in order it converges more slowly than every uniform IGA path (1.00 against 2.00-2.00)" in report
    assert "against the cheapest IGA run (any knots) it needs more or fewer unknowns and more or less CPU time" \
        in report
    dof, cpu = fem[-1]["shell_n_dof"] / iga[1]["shell_n_dof"], fem[-1]["cpu_s"] / iga[1]["cpu_s"]
    assert f"0.1 %: {dof:.1f}x the unknowns and {cpu:.1f}x the CPU time" in report


def test_fem_shell_rows_of_the_electro_study_are_judged_against_the_iga_reference(tmp_path):
    """Fig. 8's FEM curve: synthetic 2 V rows, the IGA shell's converged at a (two levels per direction: the
    reference is the finest run's), the triangle shell's a + 0.5 / n (order 1 in h ~ 1 / n). Adding them leaves the
    reference as it was; their errors, orders and own limit are the synthetic ones; the report tabulates them."""
    from studies.refinement_report import write_report
    from studies.refinement_summary import FEM_PATH, electro_summary

    a = 12.34

    def row(label, axial, **kw):
        return {"study": "electro", "label": label, "status": "ok", "axial_um": axial, "target_load": 2.0,
                "load_avg": 1.0, "wall_s": 60.0, "cpu_s": 50.0, "shell_s": 10.0, "field_s": 40.0, "mesh_s": 5.0,
                "solve_s": 30.0, "traction_s": 5.0, "element": "P2", "field_n_dof": 11000, **kw}

    iga = [row("ed_p3_n24_P2_h0.4", a, degree=3, ctrl_per_dir=24, n_ctrl=576, shell_n_dof=1389,
               membrane_size_um=0.4),
           row("ed_p3_n12_P2_h0.4", a - 1e-4, degree=3, ctrl_per_dir=12, n_ctrl=144, shell_n_dof=273,
               membrane_size_um=0.4),
           row("ed_p3_n24_P2_h0.6", a + 7e-3, degree=3, ctrl_per_dir=24, n_ctrl=576, shell_n_dof=1389,
               membrane_size_um=0.6)]
    fem = [row(f"ed_fem_n{n}_P2_h0.4", a + 0.5 / n, degree=1, ctrl_per_dir=math.nan, n_ctrl=(n + 1) * (n + 2) // 2,
               shell_n_dof=3 * n * n // 2, membrane_size_um=0.4, method="fem", refinement=n) for n in (16, 24, 32)]
    alone, s = electro_summary(iga), electro_summary(iga + fem)
    assert s["reference"] == alone["reference"] and s["reference"]["value"] == pytest.approx(a, abs=1e-12)
    for r in fem:
        assert s["rel_errors"][r["label"]] == pytest.approx(0.5 / r["refinement"] / a, rel=1e-9)
    assert s["fem_rates"] == pytest.approx([1.0, 1.0], rel=1e-9)
    assert s["fem_fit"]["value"] == pytest.approx(a, abs=1e-9) and s["fem_fit"]["rate"] == pytest.approx(1.0)
    # 0.5 / n / a within 0.5 % from n = 16 on, within 0.1 % from n = 41: the FEM column's cheapest and not reached
    assert s["levels"]["0.005"]["by_group"][FEM_PATH]["label"] == "ed_fem_n16_P2_h0.4"
    assert s["levels"]["0.001"]["by_group"][FEM_PATH] is None
    write_report(tmp_path, iga + fem, {"tweezers": None, "electro": s, "sets": None, "field": None}, False)
    report = (tmp_path / "report.md").read_text()
    assert "| ed_fem_n32_P2_h0.4 | FEM n = 32 / 561 nodes / 1536 |" in report
    assert "falls at orders 1.00, 1.00 in h ~ 1 / n" in report and "0.00 % from the IGA reference" in report
    assert (tmp_path / "electro_convergence.png").stat().st_size > 5000


def test_quick_tweezers_extrapolation_is_sane(quick_tweezers):
    summary = json.loads((quick_tweezers / "study.json").read_text())["summary"]["tweezers"]
    ref = summary["reference"]
    runs = json.loads((quick_tweezers / "study.json").read_text())["runs"]
    path = summary["reference_path"]
    axial = [r["axial_um"] for r in sorted((r for r in runs if refinement_path(r) == path),
                                           key=lambda r: r["ctrl_per_dir"])]
    # the limit lies beyond the finest run, on the side the sequence moves to, within a few last changes
    last = axial[-1] - axial[-2]
    assert np.sign(ref["value"] - axial[-1]) == np.sign(last)
    assert abs(ref["value"] - axial[-1]) <= 3 * abs(last)
    # at least its own correction, and at least the gap to the next-best refinement path
    assert ref["error"] >= abs(ref["value"] - axial[-1]) * (1 - 1e-12)
    others = [f for k, f in summary["fits"].items() if k != path and f["error"] is not None]
    assert ref["error"] >= min(abs(f["value"] - ref["value"]) for f in others) * (1 - 1e-12) or \
        ref["error"] <= min(f["error"] for f in others)
    assert abs(ref["value"] - PAPER_AXIAL_200PN) < 0.1 * PAPER_AXIAL_200PN  # the same experiment as the paper's
    for level, entry in summary["levels"].items():
        best = entry["cheapest"]
        assert best is None or best["rel_error"] <= float(level)
        saves = summary["grading_saves"][level]
        if saves["saves"] is not None:  # the two cheapest runs and the ratios of their costs
            assert saves["saves"]["wall_s"] == pytest.approx(saves["uniform"]["wall_s"] / saves["graded"]["wall_s"])


def test_quick_tweezers_study_writes_plots_and_a_report_linking_them(quick_tweezers):
    report = (quick_tweezers / "report.md").read_text()
    for png in ("tweezers_convergence.png", "tweezers_cost.png"):
        assert (quick_tweezers / png).stat().st_size > 5000
        assert f"({png})" in report
    assert "15.894" in report and "4,959 s" in report and "48,075 s" in report


@pytest.mark.mpi
def test_quick_electro_run_joins_the_table_with_its_time_split(quick_tweezers):
    done = subprocess.run([sys.executable, "-m", "studies.refinement", "--quick", "--only", "electro",
                           "--timeout", "150", "--out", str(quick_tweezers)],
                          cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=320)
    assert done.returncode == 0, done.stderr
    data = json.loads((quick_tweezers / "study.json").read_text())
    assert [r["study"] for r in data["runs"]].count("tweezers") == 14  # the other study's rows are kept
    rows = {r["label"]: r for r in data["runs"] if r["study"] == "electro"}
    assert set(rows) == {"ed_p2_n8_P1_h0.8", "ed_fem_n8_P1_h0.8"}  # the IGA shell's and the triangle shell's
    for row in rows.values():
        assert row["status"] == "ok", row["message"]
        assert row["field_n_dof"] > 0 and row["shell_n_dof"] > 0 and row["axial_um"] > 0
        parts = row["shell_s"] + row["mesh_s"] + row["solve_s"] + row["traction_s"]
        assert 0 < parts <= row["wall_s"]  # the parts are inside the run's wall time
        assert row["cpu_s"] > 0
    assert rows["ed_fem_n8_P1_h0.8"]["method"] == "fem" and rows["ed_fem_n8_P1_h0.8"]["n_ctrl"] == 45
    report = (quick_tweezers / "report.md").read_text()
    assert "electro_timing.png" in report and (quick_tweezers / "electro_timing.png").exists()
    assert "measured, to 1 V" in report


def test_rerunning_one_run_keeps_the_other_rows(tmp_path):
    # --run LABEL replaces only that row; an unknown label is refused before anything runs
    table = study_table(tmp_path, True, ())
    for label in ("tw_p2_n7", "tw_p3_n7"):
        table.add({"study": "tweezers", "label": label, "status": "ok"})
    kept = study_table(tmp_path, True, ("tweezers",), ("tw_p3_n7",)).rows
    assert [r["label"] for r in kept] == ["tw_p2_n7"]
    with pytest.raises(ValueError, match="run = 'nope'"):
        run_study(tmp_path, quick=True, only=("tweezers",), labels=("nope",))


def test_report_says_beside_the_paper_when_rows_are_unlike_it():
    """Issue 12, item 8: quick 1 V rows beside Table 4 and the paper's 2 V value, a level the table calls not
    judged, and a time split that leaves part of the wall time out, each said in the same line."""
    from studies.refinement_report import _at_voltage, _lessons, _table4

    row = {"study": "electro", "status": "ok", "label": "ed_quick", "ctrl_per_dir": 8, "shell_n_dof": 93,
           "field_n_dof": 1000, "cpu_s": 20.0, "wall_s": 12.0, "target_load": 1.0, "shell_s": 1.0, "mesh_s": 1.0,
           "solve_s": 1.0, "traction_s": 0.0}
    ours = [line for line in _table4([row]) if "ed_quick" in line]
    assert len(ours) == 1 and "not the paper's 2 V: not comparable" in ours[0]
    assert "not comparable" in _at_voltage([row]) and "not comparable" not in _at_voltage([{**row, "target_load": 2.0}])
    level = {"resolvable": False, "cheapest": None, "by_group": {"p=3": {"shell_n_dof": 399, "wall_s": 1.7}}}
    summary = {"tweezers": {"levels": {"0.01": level, "0.001": level}}}
    lines = _lessons([row], summary)
    assert [line for line in lines if ", 1 % on" in line] == \
        ["- Shell (tweezers), 1 % on the axial diameter: not judged (below the reference's own uncertainty)."]
    split = next(line for line in lines if "Coupled run" in line)
    assert "the rest (75 %" in split  # 3 of the 12 s are shell, mesh and solve


def test_study_rows_through_two_process_workers_equal_the_serial_rows(quick_tweezers, tmp_path):
    # the engine changes when a run happens, never what it computes
    from coupling.executors import make_executor

    labels = ("tw_p2_n7", "tw_p3_n10")
    with make_executor("process", 2) as pool:
        run_study(tmp_path, quick=True, only=("tweezers",), labels=labels, executor=pool, log=lambda *_: None)
    pooled = {r["label"]: r["axial_um"] for r in json.loads((tmp_path / "study.json").read_text())["runs"]}
    serial = {r["label"]: r["axial_um"] for r in json.loads((quick_tweezers / "study.json").read_text())["runs"]}
    assert pooled == {label: serial[label] for label in labels}
