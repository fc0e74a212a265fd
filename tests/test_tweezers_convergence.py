"""benchmarks.tweezers_convergence's analysis: Richardson on h = 1/spans recovers an exact power law per degree,
and the converged value combines the degrees with the spread between them."""
import pytest

from benchmarks.tweezers_convergence import analyse, optimal_rate


def rows(p, limit, b, rate, spans):
    return [{"degree": p, "spans": m, "status": "ok", "axial_um": limit - b * m ** -rate} for m in spans]


def test_power_law_sequences_give_their_limit_rate_and_spread():
    runs = rows(3, 17.08, 40.0, 4.0, (8, 16, 32)) + rows(4, 17.09, 90.0, 5.0, (8, 12, 16, 24, 32))
    runs += [{"degree": 4, "spans": 48, "status": "failed"}]  # a failed run is left out of the fits
    result = analyse(runs)
    three, four = result["per_degree"][3], result["per_degree"][4]
    assert three["finest"]["rate"] == pytest.approx(4.0, rel=1e-6)
    assert three["finest"]["value"] == pytest.approx(17.08, abs=1e-9)
    assert [f["rate"] for f in four["fits"]] == pytest.approx([5.0] * 3, rel=1e-6)
    assert four["spans"] == [8, 12, 16, 24, 32] and four["optimal_rate"] == optimal_rate(4)
    converged = result["converged"]
    assert converged["value_um"] == pytest.approx(17.085, abs=1e-9)
    assert converged["spread_between_degrees_um"] == pytest.approx(0.01, abs=1e-9)
    assert converged["uncertainty_um"] == pytest.approx(0.005, abs=1e-9)  # half the spread: the fits are exact



@pytest.mark.parametrize("m0", [8, 12])
def test_nested_ratio_keeps_every_coarser_break(m0):
    import numpy as np

    from benchmarks.tweezers_convergence import RATIO, nested_ratio
    from shell_iga.nurbs import graded_breaks

    assert nested_ratio(m0, m0) == RATIO
    coarse = graded_breaks(m0, RATIO)
    for k in (1, 2, 3):
        fine = graded_breaks(m0 * 2 ** k, nested_ratio(m0 * 2 ** k, m0))
        assert np.allclose(fine[:: 2 ** k], coarse, rtol=0, atol=1e-15)
        spans = np.diff(fine)  # each coarse span split into 2^k spans of the finer geometric sequence
        assert np.allclose(spans[1:] / spans[:-1], (spans[1] / spans[0]), rtol=1e-12)


def test_the_knot_line_runs_record_the_edge_the_hinge_turns_and_the_clamp_does_not():
    """`--contact hinged` / `knot` on the cheapest net (p = 2, 8 outer spans): both reach 200 pN; the hinged edge
    turns (a kink) and stays stretched, within 0.1 % of the value the fine hinged nets converge to (14.83224 um,
    p = 3 and 4 at 32 and 64 spans, docs/bead_contact.md section 2c); the clamped edge keeps the cap's slope."""
    from benchmarks.tweezers_convergence import one_run

    hinged, clamped = (one_run(2, 8, 1.0, 16, 300.0, contact=c) for c in ("hinged", "knot"))
    assert hinged["status"] == clamped["status"] == "ok", (hinged["message"], clamped["message"])
    assert hinged["edge_kink_deg"] > 10.0 and hinged["edge_min_area_ratio"] > 1.0
    assert abs(hinged["axial_um"] / 14.83224 - 1.0) < 1e-3
    assert clamped["edge_kink_deg"] < 1e-3
