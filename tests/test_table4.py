"""studies.table4's analysis on synthetic rows whose convergence is known by construction (issue 19, item 6)."""
from __future__ import annotations

import math

import pytest

from coupling.scene import load_scene
from studies.refinement_runs import SCENES
from studies.table4 import STATE, match, state_error, table4_markdown, table4_specs

EXACT = {"axial_um": 12.34, "transverse_um": 5.46, "polar_um": 2.51, "force_z_half_pN": 152.0}


def _row(label, field_dof, error, cpu, status="ok", h=math.nan):
    """A run whose every state quantity is off the exact state by the relative `error` (diameters larger, the
    force smaller, so that the signs differ)."""
    row = {k: v * (1 + error) for k, v in EXACT.items()}
    row["force_z_half_pN"] = EXACT["force_z_half_pN"] * (1 - error)
    return {**row, "label": label, "status": status, "field_n_dof": field_dof, "cpu_s": cpu, "wall_s": cpu / 2,
            "message": "", "ctrl_per_dir": 24, "shell_n_dof": 1740, "load_avg": 3.0, "membrane_size_um": h}


def _rows():
    # IGA converges as h^4 (errors 1e-3, 1e-3 / 16 after a 2x refinement), FEM as h^2 from 4e-3: FEM reaches the IGA
    # default's 1e-3 between h = 0.4 and 0.3 (4e-3 * (0.3 / 0.4)^2 = 2.25e-3, 4e-3 * (0.2 / 0.4)^2 = 1e-3 - epsilon)
    return [_row("t4_iga_default", 3000, 1e-3, 40.0), _row("t4_iga_fine", 10000, 1e-3 / 16, 120.0),
            _row("t4_fem_P2_h0.4", 11000, 4e-3, 200.0, h=0.4), _row("t4_fem_P2_h0.3", 20000, 2.25e-3, 380.0, h=0.3),
            _row("t4_fem_P2_h0.2", 45000, 0.999e-3, 900.0, h=0.2)]


def test_state_error_is_the_largest_relative_difference():
    ref = dict(EXACT)
    row = dict(EXACT, polar_um=EXACT["polar_um"] * 1.01)
    assert state_error(row, ref) == pytest.approx(0.01)
    row["force_z_half_pN"] = EXACT["force_z_half_pN"] * 0.98
    assert state_error(row, ref) == pytest.approx(0.02)


def test_the_cheapest_fem_run_at_the_iga_default_error_is_the_match():
    m = match(_rows())
    # the IGA path's two finest runs differ by ~9.4e-4, FEM's by ~1.25e-3: the reference is IGA's finest
    assert m["reference"] == "t4_iga_fine"
    # errors against the reference, not the exact state: (1 + 1e-3) / (1 + 6.25e-5) - 1 for the IGA default
    assert m["errors"]["t4_iga_default"] == pytest.approx((1e-3 - 1e-3 / 16) / (1 - 1e-3 / 16), rel=1e-9)
    assert m["fem_match"] == "t4_fem_P2_h0.2"  # h = 0.3 (2.25e-3) does not reach it
    assert m["cpu_ratio"] == pytest.approx(40.0 / 900.0)
    assert m["wall_ratio"] == pytest.approx(40.0 / 900.0)
    assert m["field_dof_ratio"] == pytest.approx(3000 / 45000)
    assert m["resolved"] is None  # two runs on the reference's path: its own error is not estimated


def test_the_reference_error_is_the_geometric_tail_of_its_path():
    # a coarser IGA run (1.6e-2): the path's errors fall by 16x per level, so the changes d1, d2 form the geometric
    # series whose tail beyond the finest run is the finest run's own error, 6.25e-5
    rows = [_row("t4_iga_coarse", 1000, 1.6e-2, 10.0)] + _rows()
    m = match(rows)
    assert m["reference"] == "t4_iga_fine"
    assert m["reference_error"] == pytest.approx(1e-3 / 16, rel=0.03)
    assert m["resolved"]  # the IGA default's error (9.4e-4) is far above the reference's own


def test_the_other_methods_limit_measures_the_references_own_error():
    # FEM exactly as h^2 toward the exact state: its Richardson limit is the exact state, so its distance from the
    # IGA reference is the reference's own error, 6.25e-5 (relative to the reference: the force is below exact)
    rows = _rows()[:2] + [_row(f"t4_fem_P2_h{h:g}", n, 4e-3 * (h / 0.4) ** 2, 100.0, h=h)
                          for h, n in ((0.4, 11000), (0.3, 20000), (0.2, 45000))]
    m = match(rows)
    check = m["cross_check"]
    assert m["reference"] == "t4_iga_fine" and check["runs"] == [r["label"] for r in rows[2:]]
    assert check["difference"] == pytest.approx(1e-3 / 16 / (1 - 1e-3 / 16), rel=1e-6)
    assert all(r == pytest.approx(2.0, abs=1e-6) for r in check["rate"].values())
    assert check["uncertainty"] == pytest.approx(1e-3, rel=2e-3)  # the correction beyond the finest FEM run
    assert check["iga_default_difference"] == pytest.approx(1e-3, rel=1e-6)  # the IGA default's own 1e-3 off exact
    assert match(_rows()[:2] + rows[3:])["cross_check"] is None  # two runs on each path: no limit
    # IGA not converging (1e-3, 3e-3 off: gap 2e-3 > FEM's 1.25e-3): the FEM path is the reference and gives the limit
    m = match([_row("t4_iga_default", 3000, 1e-3, 40.0), _row("t4_iga_fine", 6000, 3e-3, 80.0)] + rows[2:])
    assert m["reference"] == "t4_fem_P2_h0.2" and m["cross_check"]["runs"] == [r["label"] for r in rows[2:]]
    assert m["cross_check"]["iga_default_difference"] == pytest.approx(1e-3, rel=1e-6)


def test_failed_rows_count_for_nothing_and_no_match_says_why():
    rows = _rows()
    rows[-1]["status"] = "failed"
    m = match(rows)
    assert m["fem_match"] is None and "no FEM run reaches" in m["reason"]
    # FEM's errors against the IGA reference (its 6.25e-5 off the exact state) fall at order ~2 from h = 0.4 to 0.3,
    # so the IGA default's 9.4e-4 needs h ~ 0.4 (9.4e-4 / 4e-3)^(1/2) ~ 0.19 um
    h, q = m["fem_size_needed"]
    assert q == pytest.approx(2.0, abs=0.1) and h == pytest.approx(0.4 * (9.4e-4 / 4e-3) ** 0.5, rel=0.05)
    # the IGA default as the only IGA run finished: FEM's finest is the reference and so matches trivially; two FEM
    # runs cannot say how far the reference itself is off
    m = match([rows[0]] + rows[2:4])
    assert m["reference"] == "t4_fem_P2_h0.3" and m["fem_match"] == "t4_fem_P2_h0.3" and m["resolved"] is None
    assert "the reference itself" in table4_markdown([rows[0]] + rows[2:4], m, quick=False)
    # an IGA default that is itself the finest of the reference path cannot be measured
    m = match([_row("t4_iga_default", 3000, 0.0, 40.0), _row("t4_iga_coarse", 1000, 1e-6, 10.0)] + rows[2:4])
    assert m["reference"] == "t4_iga_default" and "reference" in m["reason"]
    assert match(rows[:1])["reference"] is None


def test_markdown_quotes_the_paper_beside_the_rows():
    rows = _rows()
    rows.append(dict(_row("t4_fem_P2_h0.25", math.nan, math.nan, math.nan, "failed"), message="timeout after 9 s"))
    text = table4_markdown(rows, match(rows), quick=False)
    assert "| NURBS, p = 3 (paper) | 24 | 1,740 | 28 (N_ctrl^(1/3)) | 22,040 | 4,959 |" in text
    assert "48,075" in text and "0.103" in text  # 4959 / 48075
    assert "t4_iga_fine (reference)" in text and "timeout after 9 s" in text
    assert f"{40.0 / 900.0:.3f}" in text


@pytest.mark.parametrize("quick", [True, False])
def test_every_row_is_a_valid_scene_of_its_own_method(quick):
    specs = table4_specs(quick)
    assert {s.label for s in specs} >= {"t4_iga_default", "t4_iga_fine"}
    for spec in specs:
        scene = load_scene(SCENES / spec.scene, list(spec.overrides))
        method = scene["electric"]["method"]
        assert scene["electric"]["voltage_V"] == (1.0 if quick else 2.0)
        if spec.label.startswith("t4_femshell"):  # the triangle shell with the field its label ends with
            assert scene["discretization"]["method"] == "fem"
            assert method == ("iga" if spec.label.endswith("_iga") else "fem")
            continue
        assert method == ("iga" if spec.label.startswith("t4_iga") else "fem")
    assert len(STATE) == 4


def test_bad_options_end_with_exit_2_before_any_run(tmp_path, capsys):
    from studies.table4 import main

    assert main(["--timeout", "0", "--out", str(tmp_path)]) == 2
    assert main(["--report-only", "--out", str(tmp_path)]) == 2
    assert main(["--run", "t4_fem_P2_h9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--timeout = 0" in err and "no table4.json" in err and "t4_fem_P2_h9" in err
    assert not (tmp_path / "runs").exists()


def test_the_refinement_report_sets_table4_json_beside_the_paper(tmp_path):
    import json

    from studies.refinement_report import write_report

    empty = {"tweezers": None, "electro": None, "sets": None, "field": None}
    write_report(tmp_path, [], empty, False)
    assert "like for like" not in (tmp_path / "report.md").read_text()  # no table4.json: no section
    rows = _rows()[::-1]  # as `--run` leaves them: the rerun rows last
    rows[0]["membrane_size_um"] = None  # as json stores NaN
    (tmp_path / "table4.json").write_text(json.dumps({"quick": False, "runs": rows, "match": match(_rows())}))
    write_report(tmp_path, [], empty, False)
    text = (tmp_path / "report.md").read_text()
    section = text[text.index("## Table 4 like for like"):]
    assert "| NURBS, p = 3 (paper) | 24 | 1,740 |" in section and "12.05 / 5.56 / 1.9 | 140.8" in section
    # every row of table4.json, IGA first, and the verdict of the stored match: 40 / 900 s CPU
    lines = [line.split(" |")[0] for line in section.splitlines() if line.startswith("| t4_")]
    assert lines == ["| t4_iga_default", "| t4_iga_fine (reference)", "| t4_fem_P2_h0.4", "| t4_fem_P2_h0.3",
                     "| t4_fem_P2_h0.2"]
    assert "matched by t4_fem_P2_h0.2" in section and f"CPU time {40.0 / 900.0:.3f}" in section
    assert "(loads 3.0 and 3.0)" in section  # a wall ratio says at which loads it was measured
    assert "Richardson on t4_fem_P2_h0.4, t4_fem_P2_h0.3, t4_fem_P2_h0.2" in section
    assert "from the IGA default" in section


def test_the_triangle_shells_rows_stay_off_the_field_paths_and_make_the_four_rows():
    """t4_femshell_*: the triangle shell's rows (issue 24) are not on either field's path (a triangle-shell row 3e-3
    off would otherwise be the FEM path's finest), their state error is against the same reference, and the four
    rows shell x field carry the shells' differences and CPU ratios."""
    from studies.table4 import shells

    rows = _rows()
    fem_shell = [dict(_row("t4_femshell_iga", 3000, 4e-3, 20.0), degree=1, n_ctrl=561, refinement=32),
                 dict(_row("t4_femshell_fem_P2_h0.4", 80000, 4.5e-3, 100.0, h=0.4), degree=1, n_ctrl=561,
                      refinement=32)]
    m, alone = match(rows + fem_shell), match(rows)
    assert {k: m[k] for k in ("reference", "fem_match", "cpu_ratio")} == \
        {k: alone[k] for k in ("reference", "fem_match", "cpu_ratio")}
    assert m["errors"]["t4_femshell_iga"] == pytest.approx(state_error(fem_shell[0], rows[1]))
    four = shells(rows + fem_shell)
    assert four["iga"]["fem_shell"] == "t4_femshell_iga" and four["fem"]["iga_shell"] == "t4_fem_P2_h0.4"
    assert four["iga"]["difference"] == pytest.approx(state_error(fem_shell[0], rows[0]))
    assert four["iga"]["cpu_ratio"] == pytest.approx(40.0 / 20.0) and four["fem"]["cpu_ratio"] == pytest.approx(2.0)
    text = table4_markdown(rows + fem_shell, {**m, "shells": four}, quick=False)
    assert "| t4_femshell_iga | 23.7 (FEM n = 32) |" in text
    assert "| FEM shell (triangles) | t4_femshell_iga: 20.0 s (load 3.0)" in text
