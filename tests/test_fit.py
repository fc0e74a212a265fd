"""studies.fit: bad data refused by name (exit 2), the run cache (a refit runs no model), the scaling of the
network, and a noise-free synthetic curve recovered on a coarse tweezers scene."""
import json
from pathlib import Path

import numpy as np
import pytest

from coupling import api
from coupling.errors import RunFailed
from coupling.scene import SceneError
from studies.fit import (FAILED_RESIDUAL, confidence_interval, interpolate, main, model_curve, moduli, prepared,
                         profile_ends, residuals, run_key, stiffened)
from studies.fit_data import MeasuredCurve, write_curve
from studies.synthetic import noisy, synthetic_curve

ROOT = Path(__file__).resolve().parent.parent
SCENE = str(ROOT / "scenes" / "optical_tweezers.toml")
COARSE = ["discretization.degree=2", "discretization.ctrl_per_dir=7", "discretization.grading_ratio=1",
          "tweezers.steps=4", "tweezers.force_pN=100", "output.surface_samples_per_element=0"]
SETS = [a for o in COARSE for a in ("--set", o)]


def _fit(tmp_path, data, *extra) -> int:
    return main([SCENE, "--data", str(data), "--out", str(tmp_path / "fit"), "--executor", "serial", "--quiet",
                 *SETS, *extra])


@pytest.mark.parametrize("text, says", [
    ("load,transverse_um\n10,7\n20,6\n", "missing column(s) axial_um"),
    ("load,axial_um\n-5,8\n20,9\n", "negative load -5"),
    ("load,axial_um\n10,nan\n20,9\n", "row 1, axial_um = 'nan' is not a finite number"),
    ("# one point\nload,axial_um\n20,9\n", "a single point"),
    ("load,axial_um,axial_sd_um\n10,8,0\n20,9,0.1\n", "axial_sd_um = 0: an SD must be > 0"),
    ("load,axial_um,transverse_um,axial_sd_um\n10,8,7,0.1\n20,9,6,0.1\n", "not transverse_sd_um"),
])
def test_bad_data_is_refused_by_name_with_exit_2(tmp_path, capsys, text, says):
    data = tmp_path / "bad.csv"
    data.write_text(text)
    assert _fit(tmp_path, data) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--data = '{data}'" in err and says in err
    assert not (tmp_path / "fit" / "fit.json").exists()


def test_a_fit_refuses_a_folder_that_holds_other_files(tmp_path, capsys):
    (tmp_path / "fit").mkdir()
    (tmp_path / "fit" / "notes.txt").write_text("mine")
    data = tmp_path / "d.csv"
    write_curve(data, [50.0, 100.0], {"axial_um": np.array([10.0, 12.0])})
    assert _fit(tmp_path, data) == 2 and "not a fit's" in capsys.readouterr().err


def test_the_stiffness_factor_scales_the_shear_modulus_exactly():
    scene = api.load_scene(SCENE, COARSE)
    mu, k = moduli(scene)
    assert mu == pytest.approx(6.2538, abs=1e-4)  # set 1, 3/2 links per triangle (docs/model.md: 6.25 uN/m)
    mu2, k2 = moduli(stiffened(scene, 1.25))
    assert mu2 / mu == pytest.approx(1.25, rel=1e-12)
    # only the network's part of the area modulus K = k_s + 2 mu scales; the area penalty k_s stays
    assert k2 - k == pytest.approx(2 * (mu2 - mu), rel=1e-9)


def test_the_cache_key_is_the_resolved_scene():
    scene = prepared(api.load_scene(SCENE, COARSE))
    assert run_key(scene) == run_key(api.scene_from_dict(scene))  # a default written out is the same run
    assert run_key(stiffened(scene, 1.1)) != run_key(scene)


def test_the_spline_through_16_steps_is_a_64_step_run_to_1e_2_um(tmp_path):
    # the fit interpolates the model curve at the data's loads (studies.fit.interpolate); Mills' loads to 193 pN
    loads = np.array([16.0, 19.4, 30.5, 38.0, 46.7, 67.5, 87.6, 108.8, 130.0, 151.0, 173.0, 193.0])
    runs = [model_curve(prepared(api.load_scene(SCENE, COARSE + [f"tweezers.steps={n}", "tweezers.force_pN=193"])),
                        tmp_path / str(n)) for n in (16, 64)]
    for column in ("axial_um", "transverse_um"):
        error = np.abs(interpolate(runs[0], column, loads) - interpolate(runs[1], column, loads))
        assert error.max() < 0.01 and error[loads >= 30].max() < 3e-3  # the first step bends the curve most


def test_a_noise_free_synthetic_curve_is_recovered_and_a_refit_runs_no_model(tmp_path):
    scene = api.load_scene(SCENE, COARSE)
    loads, values = synthetic_curve(scene, 1.37, tmp_path / "truth")
    data = tmp_path / "syn.csv"
    write_curve(data, loads, values)
    assert _fit(tmp_path, data) == 0
    first = json.loads((tmp_path / "fit" / "fit.json").read_text())
    # to the run grid's 1e-4 in log s (studies.fit.LOG_FACTOR_RESOLUTION)
    assert first["stiffness_factor"] == pytest.approx(1.37, rel=6e-5)
    assert first["shear_modulus_uN_per_m"] == pytest.approx(1.37 * 6.253774, rel=6e-5)
    lo, hi = first["interval_uN_per_m"]
    assert lo <= first["shear_modulus_uN_per_m"] <= hi and hi - lo < 1e-3  # exact data: a vanishing interval
    # and why it is that wide (issue 22, item 22): the data are the model's own steps, so the residuals are the
    # grid's offset delta = log s_fit - log 1.37 times the Jacobian, r_c = J_c delta per column; each column's
    # variance J_c.J_c delta^2 / (n (1 - 1/m)) in the sandwich gives a half-width in log s of
    # t_7 |delta| sqrt(sum_c (J_c.J_c)^2) / (J.J sqrt(n (1 - 1/m))) <= t_7 |delta| / sqrt(n (1 - 1/m)), n = 4, m = 8
    delta = abs(np.log(first["stiffness_factor"] / 1.37))
    half = np.log(first["stiffness_factor_interval"][1] / first["stiffness_factor"])
    assert first["degrees_of_freedom"] == 7 and first["quantile"] == pytest.approx(2.364624252, rel=1e-9)
    assert 0 < half <= 1.01 * 2.364624252 * delta / np.sqrt(4 * (1 - 1 / 8))
    assert first["model_runs_new"] >= 4 and (tmp_path / "fit" / "fit.png").exists()
    assert _fit(tmp_path, data) == 0
    again = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert again["model_runs_new"] == 0 and again["model_runs_cached"] == first["model_runs_new"]
    assert again["shear_modulus_uN_per_m"] == first["shear_modulus_uN_per_m"]


def test_sds_weight_the_fit_and_the_interval_covers_the_truth(tmp_path):
    scene = api.load_scene(SCENE, COARSE)
    loads, values = synthetic_curve(scene, 0.8, tmp_path / "truth")
    data = tmp_path / "syn.csv"
    write_curve(data, loads, *noisy(values, 0.01, seed=3))
    assert _fit(tmp_path, data) == 0
    fit = json.loads((tmp_path / "fit" / "fit.json").read_text())
    # SDs are the errors unless chi^2/dof > 1 says they fall short (issue 22, item 25: then widened by it)
    chi2_dof = fit["chi_square"] / fit["degrees_of_freedom"]
    assert fit["weighted"] and fit["chi_square_per_dof"] == pytest.approx(chi2_dof, rel=1e-12)
    assert fit["residual_variance"] == pytest.approx(max(1.0, chi2_dof), rel=1e-12)
    assert fit["interval_method"].endswith("normal quantile" if chi2_dof <= 1 else "(Birge), Student t quantile")
    lo, hi = fit["stiffness_factor_interval"]
    assert lo < 0.8 < hi
    # the linearised interval's ends raise chi-square by about 1.96^2, as a linear model's would
    assert np.allclose(fit["profile_check"]["increase_at_ends"], fit["profile_check"]["expected_increase"], rtol=0.1)
    # and the profile interval's ends raise it by that exactly, to the secant's 1 % in sqrt (issue 22, item 25)
    profile = [np.log(s) for s in fit["stiffness_factor_profile_interval"]]
    by_x = {round(np.log(e["stiffness_factor"]), 9): e["cost"] for e in fit["model_runs"]}
    best = fit["chi_square"]
    for end in profile:
        assert np.sqrt((by_x[round(end, 9)] - best) / fit["profile_check"]["expected_increase"]) == \
            pytest.approx(1, abs=0.0101)
    assert profile[0] < np.log(0.8) < profile[1]


def test_resume_continues_an_interrupted_model_run_to_the_uninterrupted_curve(tmp_path):
    scene = prepared(api.load_scene(SCENE, COARSE))
    api.run(scene, tmp_path / "cut", stop_after=2)
    cut = api.Results.load(tmp_path / "cut")
    assert not cut.complete and len(cut.steps) == 2
    resumed = model_curve(scene, tmp_path / "cut", resume=True)
    whole = model_curve(scene, tmp_path / "whole")
    assert resumed["complete"] and np.allclose(resumed["axial_um"], whole["axial_um"], rtol=1e-10, atol=0)


def test_columns_chooses_the_fitted_diameters_and_refuses_others_by_name(tmp_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text("load,axial_um,axial_sd_um\n50,10,0.1\n100,12,0.1\n")
    assert _fit(tmp_path, data, "--columns", "transverse_um") == 2
    assert "--columns: 'transverse_um' is not a diameter column" in capsys.readouterr().err


def test_a_scene_without_the_network_is_refused(tmp_path, capsys):
    data = tmp_path / "d.csv"
    write_curve(data, [1.0, 2.0], {"axial_um": np.array([8.0, 9.0])})
    code = main([str(ROOT / "scenes" / "rbc_field.toml"), "--data", str(data), "--out", str(tmp_path / "fit")])
    assert code == 2 and "no membrane, so no network stiffness to fit" in capsys.readouterr().err


# ---- issue 22: the interval by hand, the loads a run does not reach, bad data and truth runs -----------------------

T_975_3 = 3.182446305  # Student's t, 97.5 % quantile, 3 degrees of freedom (tables)
Z_975 = 1.959963985


def test_the_unweighted_interval_is_the_student_t_width_by_hand():
    # m = 4 residuals +-1, dJ/dlog s = 2 each: RSS = 4, s^2 = 4/3, J^T J = 16, half = t_3 sqrt(s^2 / 16)
    half, variance, quantile = confidence_interval(np.full((4, 1), 2.0), np.array([1.0, -1.0, 1.0, -1.0]), False)
    assert quantile == pytest.approx(T_975_3, rel=1e-9) and variance == pytest.approx(4 / 3, rel=1e-12)
    assert half == pytest.approx(T_975_3 * np.sqrt(4 / 3 / 16), rel=1e-9)


def test_two_unweighted_columns_keep_their_own_scatter():
    # axial residuals +-0.1 with dJ = 1, transverse +-1 (a systematic misfit) with dJ = 0.1: pooled, the transverse
    # misfit would set the axial errors (s^2 = 4.04 / 7); each column's own variance (4 c.c / 3.5) in the
    # sandwich: Var = (4 * 0.04 / 3.5 * 1 + 4 * 4 / 3.5 * 0.01) / 4.04^2
    r = np.array([0.1, -0.1, 0.1, -0.1, 1.0, -1.0, 1.0, -1.0])
    jac = np.array([[1.0]] * 4 + [[0.1]] * 4)
    half, _, quantile = confidence_interval(jac, r, False, columns=2)
    var = (4 * 0.04 / 3.5 + 4 * 4 / 3.5 * 0.01) / 4.04 ** 2
    assert half == pytest.approx(quantile * np.sqrt(var), rel=1e-12)
    assert half < confidence_interval(jac, r, False, columns=1)[0] / 3  # the pooled one


def test_weighted_interval_widens_by_the_birge_ratio_when_chi2_per_dof_exceeds_1():
    jac = np.full((4, 1), 2.0)
    small = confidence_interval(jac, np.array([0.5, -0.5, 0.5, -0.5]), True)  # chi^2/dof = 1/3: SDs are the errors
    assert small == pytest.approx((Z_975 * np.sqrt(1 / 16), 1.0, Z_975), rel=1e-9)
    large = confidence_interval(jac, np.array([3.0, -3.0, 3.0, -3.0]), True)  # chi^2/dof = 36/3 = 12
    assert large == pytest.approx((T_975_3 * np.sqrt(12 / 16), 12.0, T_975_3), rel=1e-9)


def test_the_profile_interval_is_where_the_sum_of_squares_rises_by_the_target_by_hand():
    # S(x) - S(0) = k (e^x - 1)^2 (a residual linear in the factor s = e^x, fitted in log s): linearised at 0 the
    # rise is k x^2, half-width sqrt(t / k) = 0.5 for k = 4, t = 1; the rise reaches t at e^x = 1 -+ sqrt(t / k),
    # x = log 0.5 and log 1.5, an interval asymmetric in log s that the linearised one misses by 0.19 and 0.09
    calls = []

    def increase(xs):
        calls.append(len(xs))
        return [4.0 * np.expm1(x) ** 2 for x in xs]

    lo, hi = profile_ends(increase, 0.0, 0.5, 1.0, rtol=1e-6, max_iter=20)
    assert lo == pytest.approx(np.log(0.5), rel=1e-5) and hi == pytest.approx(np.log(1.5), rel=1e-5)
    assert len(calls) <= 10 and calls[0] == 2  # both sides in one call
    # a quadratic S: the first secant step from (0, 0) is exact, the linearised ends are the profile's
    assert profile_ends(lambda xs: [4.0 * x * x for x in xs], 0.0, 0.5, 1.0) == pytest.approx([-0.5, 0.5])


def test_a_zero_jacobian_is_refused_with_the_reason():
    with pytest.raises(RunFailed, match="zero Jacobian"):
        confidence_interval(np.zeros((3, 1)), np.ones(3), False)


def test_loads_beyond_the_run_get_the_failed_residual_and_load_0_is_the_rest_state():
    curve = {"load": np.array([0.0, 10.0, 20.0, 30.0]), "axial_um": np.array([7.8, 8.4, 9.0, 9.6])}
    data = MeasuredCurve(np.array([0.0, 15.0, 40.0]), {"axial_um": np.array([7.8, 8.0, 10.0])}, None, "test")
    r = residuals(curve, data)
    # 0: the rest state itself; 15: the spline through the (linear) curve, 8.7 - 8.0; 40: beyond the last step
    assert r[0] == 0.0 and r[1] == pytest.approx(0.7, abs=1e-12) and r[2] == FAILED_RESIDUAL
    assert np.isnan(interpolate(curve, "axial_um", np.array([30.0 * (1 + 1e-9)])))[0]


def test_data_whose_loads_are_all_0_is_refused(tmp_path, capsys):
    data = tmp_path / "zero.csv"
    data.write_text("load,axial_um\n0,8\n0,8.1\n")
    assert _fit(tmp_path, data) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "every load is 0" in err


def test_fit_data_refuses_negative_noise_and_a_truth_run_that_stops(tmp_path, capsys):
    from studies.synthetic import main as fit_data

    assert fit_data([SCENE, *SETS, "--factor", "1", "--noise", "-0.1", "--out", str(tmp_path / "c.csv")]) == 2
    assert "--noise = -0.1" in capsys.readouterr().err
    # one Newton iteration and no cut: the truth run stops at its first step
    code = fit_data([SCENE, *SETS, "--set", "solver.max_iterations=1", "--set", "solver.max_cuts=0",
                     "--factor", "1", "--out", str(tmp_path / "c.csv")])
    assert code == 1 and "the truth run (factor 1) stopped at load 0" in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()


def test_a_fit_says_when_it_reuses_its_folder_and_refuses_a_run_folder(tmp_path, capsys):
    data = tmp_path / "d.csv"
    write_curve(data, [50.0, 100.0], {"axial_um": np.array([10.0, 12.0])})
    (tmp_path / "fit" / "runs" / "abc").mkdir(parents=True)
    (tmp_path / "fit" / "runs" / "abc" / "results.json").write_text("{}")
    (tmp_path / "fit" / "fit.json").write_text("{}")
    from studies.fit import prepare_folder  # noqa: PLC0415

    assert prepare_folder(tmp_path / "fit") == 1
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text("{}")
    with pytest.raises(SceneError, match="not a fit's"):
        prepare_folder(tmp_path / "run")

