"""benchmarks.hinged_rates, the command docs/bead_contact.md section 2d's rates come from: a coarse run and its
--analyse, checked against the converged value those sections report (p = 3 and 4 on 24-64 spans)."""
import json

import pytest

from benchmarks import hinged_rates

CONVERGED_UM = 14.8322422  # docs/bead_contact.md 2d: p = 3 Richardson 40-48-64, p = 4 within 7e-10 of it


def test_the_hinged_rates_command_runs_levels_and_fits_them(tmp_path, capsys):
    out = tmp_path / "rates.jsonl"
    assert hinged_rates.main(["2", "8", "12", "16", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["spans"] for r in rows] == [8, 12, 16] and all(r["degree"] == 2 for r in rows)
    # p = 2 on 8 to 16 outer spans is within 0.1 % of the value the fine p = 3, 4 nets converge to, and closer at
    # 12 and 16 spans than at 8
    errors = [abs(r["axial_um"] - CONVERGED_UM) for r in rows]
    assert max(errors) < 1e-3 * CONVERGED_UM and max(errors[1:]) < errors[0]
    capsys.readouterr()
    assert hinged_rates.main(["--analyse", "--out", str(out)]) == 0
    fits = json.loads(capsys.readouterr().out)["p=2 geom=refit"]
    assert fits["spans"] == [8, 12, 16] and len(fits["fits"]) == 1


def test_the_command_refuses_a_held_reference_the_net_does_not_contain():
    with pytest.raises(ValueError, match="multiple"):
        hinged_rates.one_run(2, 10, geom=4)
