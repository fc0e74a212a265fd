"""Hard cases that must stay numerically stable: tweezers toward the WLC locking stretch, one huge load step, p = 5,
the collapsed pole at large deformation, stiff and soft bending, all parameter sets, the field from 1 kHz to
100 MHz, and one against two MPI ranks. Every case asserts convergence and physical sanity, never only survival."""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coupling.materials import parameter_set
from coupling.scene import load_scene
from shell_iga.constitutive import small_strain_moduli
from shell_iga.geometry import rbc_octant
from shell_iga.kinematics import areal_stretch, current_state, reference_geometry
from shell_iga.geometry import sphere_octant
from shell_iga.model import ShellModel, tweezers_model
from shell_iga.newton import (LoadStepError, NewtonOptions, follow_load_path, solve_equilibrium, solve_pseudo_transient,
                              solve_with_homotopy)
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
TWEEZERS = ROOT / "scenes" / "optical_tweezers.toml"
OPTIONS = NewtonOptions(residual_rtol=1e-8, increment_rtol=1e-8)  # the scenes' solver.tolerance
# too few for the whole 200 pN from the disc in one Newton solve (the C1 pole lets 30 suffice)
FEW_ITERATIONS = dataclasses.replace(OPTIONS, max_iterations=12)
ENV = child_env(OPENBLAS_NUM_THREADS="1")


def material(*overrides):
    return parameter_set(load_scene(TWEEZERS, list(overrides))["material"])


def model_of(degree, n, params=None):
    return tweezers_model(rbc_octant(degree, n)[0], params or material())


class LoadRecorder:
    """The model, recording every load at which the solver asks for a residual (substeps show up there)."""

    def __init__(self, model):
        self.model, self.loads = model, []

    def __getattr__(self, name):
        return getattr(self.model, name)

    def residual(self, a, load):
        self.loads.append(float(load))
        return self.model.residual(a, load)


def assert_energy_decreases(info):
    """The line search accepts a rise only below round-off, 64 eps max(|E|, 1) (shell_iga.newton._line_search)."""
    e = np.asarray(info.energy_history)
    assert np.isfinite(e).all()
    roundoff = 64 * np.finfo(float).eps * np.maximum(np.abs(e[:-1]), 1.0)
    assert np.all(np.diff(e) <= roundoff), np.diff(e)


def assert_sane_state(model, a):
    """Finite, inside the WLC domain (16_2), and on the symmetry planes the octant is cut by."""
    assert np.isfinite(a).all()
    x = model.current_control_points(a)
    assert model.shell.max_stretch_ratio(x.ravel()) < 1.0
    n_u, n_v = model.surface.shape
    P = x.reshape(n_u, n_v, 3)
    assert np.all(P[-1, :, 0] == 0) and np.all(P[:, 0, 2] == 0) and np.all(P[:, -1, 1] == 0)
    assert np.all(P[0, :, 1:] == 0) and np.ptp(P[0], axis=0).max() == 0  # the pole stays one point on the x axis


def assert_tangent_is_the_residual_derivative(model, a, load):
    """K = -dr/da: the central difference along a random direction converges to K d at second order; K symmetric."""
    K = model.tangent(a, load)
    S = K.sparse
    assert abs(S - S.T).max() <= 1e-12 * abs(S).max()
    d = np.random.default_rng(1).normal(size=model.n_dof)
    d /= np.linalg.norm(d)
    Kd = S @ d + sum(c * v * (v @ d) for c, v in K.rank_one)
    errors = [np.linalg.norm((model.residual(a - h * d, load) - model.residual(a + h * d, load)) / (2 * h) - Kd)
              for h in (2e-4, 1e-4)]
    assert errors[1] <= max(0.3 * errors[0], 1e-7 * np.linalg.norm(Kd)), errors


def mean_curvature(surface, u, v):
    """H = (e G - 2 f F + g E) / (2 (E G - F^2)) from the two fundamental forms."""
    x, xu, xv, xuu, xuv, xvv = surface.derivatives(u, v)
    n = np.cross(xu, xv)
    n /= np.linalg.norm(n, axis=1)[:, None]
    E, F, G = (xu * xu).sum(1), (xu * xv).sum(1), (xv * xv).sum(1)
    e, f, g = (xuu * n).sum(1), (xuv * n).sum(1), (xvv * n).sum(1)
    return (e * G - 2 * f * F + g * E) / (2 * (E * G - F * F))


# ---- 1. toward the WLC locking stretch ------------------------------------------------------------------------

HIGH_LOADS = np.arange(250.0, 2001.0, 250.0)


@pytest.fixture(scope="module")
def locking_path():
    model = model_of(3, 10)
    states, error = [], None
    try:
        follow_load_path(model, np.zeros(model.n_dof), HIGH_LOADS, options=OPTIONS,
                         on_step=lambda load, a, info: states.append((load, a, info)))
    except LoadStepError as err:
        error = err
    return model, states, error


def test_tweezers_toward_locking_converge_or_stop_clearly(locking_path):
    model, states, error = locking_path
    if error is not None:  # a clear stop: the message names the last converged load, the state is that one
        assert f"last converged load {error.load:g}" in str(error)
        assert error.load == (states[-1][0] if states else 0.0)
        assert_sane_state(model, error.state)
    assert len(states) >= 4, "the paper's range (200 pN) and beyond must be reachable"
    params = model.shell.params
    lock = params.L_max / params.L_0
    ratios, axial = [], []
    for load, a, info in states:
        assert info.converged
        assert_energy_decreases(info)
        assert_sane_state(model, a)
        ratios.append(model.shell.max_stretch_ratio(model.current_control_points(a).ravel()))
        axial.append(model.diameters(a).axial)
    # links approach L_max, never reach it; the cell lengthens with every force increment
    assert np.all(np.diff(ratios) > 0) and ratios[-1] < 1.0
    assert np.all(np.diff(axial) > 0)
    # every point is joined to the plane z = 0 by its v-curve, of reference length <= pi R / 2, and no line element
    # stretches beyond sqrt(tr C) < sqrt(2) lam_lock (tr C = 2/3 sum of the three link stretches squared)
    assert axial[-1] < 2 * np.sqrt(2) * lock * np.pi * 3.91 / 2
    assert_tangent_is_the_residual_derivative(model, states[-1][1], states[-1][0])


def test_an_unreachable_step_raises_naming_the_last_converged_load(locking_path):
    model, states, _ = locking_path
    load, a, _ = states[len(states) // 2]
    starved = NewtonOptions(residual_rtol=1e-8, increment_rtol=1e-8, max_iterations=1)
    with pytest.raises(LoadStepError) as caught:
        follow_load_path(model, a, [2 * load], options=starved, load0=load, max_cuts=0)
    assert f"last converged load {load:g}" in str(caught.value) and caught.value.load == load
    assert np.array_equal(caught.value.state, a)


def test_each_cut_is_reported_as_it_happens(locking_path):
    """follow_load_path tells its caller of every cut as it makes it (issue 22, item 2: 37 s of cuts printed
    nothing): with max_cuts = 2 and one Newton iteration, failures at 2L and 1.5L are cut, the third stops."""
    model, states, _ = locking_path
    load, a, _ = states[len(states) // 2]
    starved = NewtonOptions(residual_rtol=1e-8, increment_rtol=1e-8, max_iterations=1)
    cuts = []
    with pytest.raises(LoadStepError):
        follow_load_path(model, a, [2 * load], options=starved, load0=load, max_cuts=2,
                         on_cut=lambda trial, n, info: cuts.append((trial, n, info.converged)))
    assert cuts == [(2 * load, 1, False), (1.5 * load, 2, False)]


def test_cli_stopped_run_exits_1_with_one_line_and_keeps_converged_steps(tmp_path):
    small = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
             "--set", "discretization.grading_ratio=1",
             "--set", "tweezers.force_pN=3000", "--set", "tweezers.steps=15", "--quiet"]
    run = [sys.executable, "-m", "coupling.run"]
    first = subprocess.run(run + [str(TWEEZERS), *small, "--out", str(tmp_path), "--stop-after", "2"],
                           capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=300)
    assert first.returncode == 0, first.stderr
    # one Newton iteration and no cut cannot take a 200 pN step at 400 pN: the run must stop at step 3
    stopped = subprocess.run(run + ["--resume", str(tmp_path), "--set", "solver.max_iterations=1",
                                    "--set", "solver.max_cuts=0", "--quiet"],
                             capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=300)
    assert stopped.returncode == 1
    lines = stopped.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: tweezers stopped:"), stopped.stderr
    assert "last converged load 400" in lines[0] and "2 converged steps kept" in lines[0]
    # the load's unit and what to try (issue 22, item 2)
    assert "(loads in pN)" in lines[0] and "--set tweezers.steps=30" in lines[0]
    assert f"--resume {tmp_path} --set solver.max_cuts=4" in lines[0]
    results = json.loads((tmp_path / "results.json").read_text())
    assert "last converged load 400" in results["stopped"]  # where and why, on disk beside the steps
    assert results["remaining_steps"] == 13
    steps = results["steps"]
    assert [s["load"] for s in steps] == [200.0, 400.0]
    assert all(np.isfinite([s["axial_um"], s["transverse_um"], s["polar_um"]]).all() for s in steps)


# ---- 2. one load step of 200 pN ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_states():
    """The Sec. 5.1 run, 16 steps to 200 pN, at p = 3 on 10 x 10 and 16 x 16 nets."""
    states = {}
    for n in (10, 16):
        model = model_of(3, n)
        states[n] = model, follow_load_path(model, np.zeros(model.n_dof), np.linspace(0, 200, 17)[1:],
                                            options=OPTIONS)[-1][1]
    return states


def test_one_200_pN_step_recovers_the_16_step_state_by_substepping(paper_states):
    model, a16 = paper_states[10]
    recorder = LoadRecorder(model)
    # with FEW_ITERATIONS the step must be cut and re-grown
    (load, a1, info), = follow_load_path(recorder, np.zeros(model.n_dof), [200.0], options=FEW_ITERATIONS)
    assert load == 200.0 and info.converged
    assert any(0 < f < 200 for f in recorder.loads), "the single step should have needed substeps"
    assert_energy_decreases(info)
    assert_sane_state(model, a1)
    # both solved to r <= 1e-8 r_0 on the same stable branch: the states differ by K^-1 times that residual
    assert np.linalg.norm(a1 - a16) <= 1e-6 * np.linalg.norm(a16)
    d1, d16 = model.diameters(a1), model.diameters(a16)
    for key in ("axial", "transverse", "polar"):
        assert getattr(d1, key) == pytest.approx(getattr(d16, key), rel=1e-6)


def test_homotopy_reaches_the_16_step_state_where_newton_alone_fails(paper_states):
    # the coupled run's shell solve at a fixed load: FEW_ITERATIONS cannot take 200 pN from the disc, the residual
    # homotopy r(a) = (1 - t) r(0) can, and lands on the load path's equilibrium
    model, a16 = paper_states[10]
    assert not solve_equilibrium(model, np.zeros(model.n_dof), 200.0, FEW_ITERATIONS)[1].converged
    a, info = solve_with_homotopy(model, np.zeros(model.n_dof), 200.0, FEW_ITERATIONS)
    assert info.converged and info.iterations > 12
    assert np.linalg.norm(model.residual(a, 200.0)) <= 1e-6 * np.linalg.norm(model.residual(np.zeros(model.n_dof),
                                                                                          200.0))
    assert_sane_state(model, a)
    assert np.linalg.norm(a - a16) <= 1e-5 * np.linalg.norm(a16)


def test_pseudo_transient_reaches_the_16_step_state_in_fewer_iterations_than_the_homotopy(paper_states):
    # the same hard solve as above: the membrane relaxing against the drag lands on the same equilibrium, in under
    # half the homotopy's Newton iterations (measured 38 against 124 on 10 x 10, 47 against 159 on 16 x 16)
    model, a16 = paper_states[10]
    a, info = solve_pseudo_transient(model, np.zeros(model.n_dof), 200.0, model.drag_matrix(), FEW_ITERATIONS)
    homotopy = solve_with_homotopy(model, np.zeros(model.n_dof), 200.0, FEW_ITERATIONS)[1]
    assert info.converged and info.iterations < homotopy.iterations / 2
    assert_sane_state(model, a)
    assert np.linalg.norm(a - a16) <= 1e-5 * np.linalg.norm(a16)


def test_drag_lumps_the_reference_area_and_is_positive():
    # partition of unity: the lumped areas of the exact sphere octant add up to pi R^2 / 2
    model = ShellModel(sphere_octant(3.91, 3, 8), material())
    assert model.lumped_area().sum() == pytest.approx(np.pi * 3.91 ** 2 / 2, rel=1e-7)
    D = model.drag_matrix()
    assert np.all(D.diagonal() > 0) and D.nnz == D.shape[0]


# ---- 3. p = 5 on a coarse net -----------------------------------------------------------------------------------

def test_degree_5_on_a_7x7_net_converges_and_agrees_with_degree_3():
    loads = np.linspace(0, 200, 9)[1:]
    results = {}
    for degree, n in ((5, 7), (3, 12)):
        model = model_of(degree, n)
        load, a, info = follow_load_path(model, np.zeros(model.n_dof), loads, options=OPTIONS)[-1]
        assert info.converged
        assert_energy_decreases(info)
        assert_sane_state(model, a)
        if degree == 5:
            assert_tangent_is_the_residual_derivative(model, a, load)
        results[degree] = model.diameters(a).axial
    # p = 3 on 12 x 12 is within 1.3 % of the Richardson limit (test_hard_cases_slow); a 2 x 2-element p = 5 net
    # resolves the 1.1 um contact region more coarsely, so allow twice that gap again
    assert results[5] == pytest.approx(results[3], rel=0.05)
    assert results[5] > 2 * 3.91


# ---- 4. the collapsed pole at the largest deformation -----------------------------------------------------------

POLE_RINGS = (1e-4, 1e-3, 0.002, 0.005, 0.01, 0.02, 0.05)
AZIMUTH = np.linspace(0.0, 1.0, 41)


def pole_rings(surface):
    """H on the rings u = 1e-4 .. 0.05 about the collapsed pole, and on the band u = 0.05 .. 0.3 around them."""
    ring = {u: mean_curvature(surface, np.full_like(AZIMUTH, u), AZIMUTH) for u in POLE_RINGS}
    band = np.concatenate([mean_curvature(surface, np.full_like(AZIMUTH, u), AZIMUTH)
                           for u in np.linspace(0.05, 0.3, 11)])
    return ring, band


def assert_smooth_pole(surface):
    ring, band = pole_rings(surface)
    assert all(np.isfinite(h).all() for h in ring.values())
    # no spike: approaching the pole, |H| exceeds the range the neighbourhood shows by no more than the pole's own
    # direction-dependent spread, the discretisation error that must converge (test below); a spike (H ~ 1/r at a
    # cone point) would exceed it without bound
    assert max(np.abs(h).max() for h in ring.values()) <= np.abs(band).max() + np.ptp(ring[1e-4])
    # the tangent plane is continuous: the normals on a ring of radius ~u tilt by O(u)
    spread = []
    for u in (1e-4, 1e-3):
        _, xu, xv = surface.derivatives(np.full_like(AZIMUTH, u), AZIMUTH)[:3]
        n = np.cross(xu, xv)
        n /= np.linalg.norm(n, axis=1)[:, None]
        spread.append(np.arccos(np.clip(n @ [1.0, 0.0, 0.0], -1, 1)).max())
    assert spread[0] < 0.2 * spread[1] and spread[1] < 0.01


def pole_curvature_spread(surface):
    """max - min of H over the ring u = 1e-4: zero on a surface whose curvature is continuous at the pole."""
    return np.ptp(pole_rings(surface)[0][1e-4])


def test_pole_stays_smooth_at_200_pN_and_its_curvature_converges(paper_states):
    coarse, fine = (m.current_surface(a) for m, a in (paper_states[10], paper_states[16]))
    assert_smooth_pole(fine)
    # a collapsed pole is C1, not C2: H has a direction-dependent limit there, a discretisation error that must
    # shrink at least linearly in the element size (7 -> 13 elements per direction)
    assert pole_curvature_spread(fine) <= 7 / 13 * pole_curvature_spread(coarse)


def test_pole_has_no_curvature_spike_toward_locking(locking_path):
    # at 2000 pN a fold (H up to 5 1/um) runs along the plane y = 0 through the pole; approaching the pole |H|
    # stays within the fold's own range, and the tangent plane stays continuous
    model, states, _ = locking_path
    assert_smooth_pole(model.current_surface(states[-1][1]))


@pytest.mark.xfail(strict=True, reason="at 2000 pN (p=3, 10x10) H on the ring u=1e-4 runs from 0.20 to 5.3 1/um "
                   "(0.63 to 5.3 on 16x16): the fold along y = 0 crosses the pole, which is C1, not C2, so its "
                   "curvature has a direction-dependent limit; the rational quarter circles cannot represent the "
                   "anisotropic quadratic terms a C2 pole needs. See docs/model.md")
def test_pole_curvature_is_continuous_toward_locking(locking_path):
    model, states, _ = locking_path
    surface = model.current_surface(states[-1][1])
    ring, band = pole_rings(surface)
    assert pole_curvature_spread(surface) <= 0.1 * np.ptp(band)


# ---- 5. bending stiffness and parameter sets --------------------------------------------------------------------

def _tweezers_at_200(params, n_steps=8):
    model = model_of(3, 10, params)
    load, a, info = follow_load_path(model, np.zeros(model.n_dof), np.linspace(0, 200, n_steps + 1)[1:],
                                     options=OPTIONS)[-1]
    assert info.converged
    assert_energy_decreases(info)
    assert_sane_state(model, a)
    return model, a


def test_stiffer_bending_deforms_less():
    base = material().beta_k_c
    axial = []
    for factor in (0.1, 1.0, 10.0):
        model, a = _tweezers_at_200(material(f"material.kc_kBT={factor * base}"))
        assert model.shell.params.beta_k_c == pytest.approx(factor * base)
        axial.append(model.diameters(a).axial)
    assert axial[0] > axial[1] > axial[2]


@pytest.mark.parametrize("name", ["set1", "set2", "set3", "set4"])
def test_every_parameter_set_converges_holding_volume_and_area(name):
    params = material(f"material.parameter_set='{name}'")
    model, a = _tweezers_at_200(params)
    x = model.current_control_points(a).ravel()
    assert model.diameters(a).axial > 2 * 3.91
    # volume: E(a) <= E(0) at the minimum and the other terms are >= their stress-free reference values, so the
    # full-cell penalty k_v (v - V)^2 / (2 V) cannot exceed the work of the beads 2 F dz <= 2 F (axial - 2 R)
    V = model.shell.reference_volume
    dv = abs(model.shell.volume(x) - V) / V
    work = 2 * 200.0 * (model.diameters(a).axial - 2 * 3.91)
    assert dv <= np.sqrt(2 * work / (model.shell.k_v * 8 * V))
    # local area outside the contact cylinder: the bead force crosses its rim (perimeter pi D) as a tension
    # N <= F / (pi D), which changes area by at most N / K (K the small-strain area modulus; the WLC stiffens)
    ref = reference_geometry(model.quad, model.X)
    Lam = areal_stretch(current_state(model.quad, x), ref)
    outside = ref.X[:, 0] ** 2 + ref.X[:, 1] ** 2 > (1.1 / 2) ** 2
    _, K = small_strain_moduli(params)
    assert np.abs(Lam[outside] - 1).max() <= 200.0 / (np.pi * 1.1 * K)


# ---- 6. the field from 1 kHz to 100 MHz -------------------------------------------------------------------------

FREQUENCIES = (1e3, 1e4, 1e5, 2e5, 5e5, 1e6, 2e6, 1e7, 1e8)  # dense about the membrane's corner, ~0.3-0.5 MHz
FIELD_COARSE = ["field_mesh.membrane_size_um=0.8", "field_mesh.element='P1'", "field_mesh.geometry_order=1",
                "field_mesh.max_size_um=5.0"]


def bulk_field(electric, frequency):
    """|E| [V/m] between the electrodes without the cell: the two double layers (Y_e = G_e + i w C_e) in series
    with the gap d = 2 Lz of complex conductivity sigma* = sigma + i w eps (current density J = V / Z)."""
    from field_fem import units

    w = units.angular_frequency(frequency)
    sigma = electric["sigma_out_S_per_m"] + 1j * w * electric["eps_out"] * 8.8541878128e-12
    y_e = electric["electrode_G_S_per_m2"] + 1j * w * electric["electrode_C_F_per_m2"]
    gap = 2 * 10e-6
    return abs(electric["voltage_V"] / (2 / y_e + gap / sigma) / sigma)


@pytest.fixture(scope="module")
def field_sweep():
    from coupling.fields.fem import electrical_parameters
    from coupling.fields.interface import exact_sphere
    from coupling.model import membrane_patch
    from field_fem.potential import import_mesh, solve_potential
    from field_fem.traction import membrane_traction
    from meshes.domain import build_octant_domain
    from shell_iga.kinematics import normal_and_area
    from shell_iga.quadrature import gauss_quadrature

    scene = load_scene(ROOT / "scenes" / "rbc_field.toml", FIELD_COARSE)
    surface, _ = membrane_patch(scene)
    m = scene["field_mesh"]
    mesh = import_mesh(build_octant_domain(surface, box=tuple(m["box_um"]), membrane_size=m["membrane_size_um"],
                                           growth=m["growth"], max_size=m["max_size_um"],
                                           order=m["geometry_order"]))
    s = current_state(gauss_quadrature(surface), surface.control_points.reshape(-1, 3))
    normals, _ = normal_and_area(s)
    pole = surface.evaluate(np.array([1.0]), np.array([1.0]))  # (0, 0, R): the membrane point along the field
    points, normals = np.vstack([s[:, 0], pole]), np.vstack([normals, [[0.0, 0.0, 1.0]]])
    sweep = []
    for f in FREQUENCIES:
        at_f = load_scene(ROOT / "scenes" / "rbc_field.toml", FIELD_COARSE + [f"electric.frequency_Hz={f}"])
        solution = solve_potential(mesh, electrical_parameters(at_f, at_f["electric"]["voltage_V"]), degree=1)
        sample = membrane_traction(solution, points, normals)
        E = bulk_field(at_f["electric"], f)
        sphere = exact_sphere(at_f, E).jump(pole)[0]
        sweep.append({"f": f, "jump": sample["jump"], "traction": sample["traction"], "E": E, "sphere": sphere})
    return sweep, pole[0, 2]


def test_field_converges_at_every_frequency(field_sweep):
    sweep, a = field_sweep
    for s in sweep:
        assert np.isfinite(s["jump"]).all() and np.isfinite(s["traction"]).all(), s["f"]
        assert np.abs(s["jump"]).max() < 2.0  # never more than the applied voltage
        # nor, anywhere on the membrane, more than a sphere of the cell's extent a along the field takes at low
        # frequency: 1/(1 - n) E a with n <= 1/3 (measured max 1.23 E a at 1 kHz, at the pole; 0.031 at 100 MHz)
        assert np.abs(s["jump"]).max() <= 1.5 * s["E"] * 1e-6 * a, s["f"]


def test_transmembrane_potential_follows_the_single_shell_trend(field_sweep):
    sweep, a = field_sweep
    jump = np.array([abs(s["jump"][-1]) for s in sweep])
    sphere = np.array([abs(s["sphere"]) for s in sweep])
    E = np.array([s["E"] for s in sweep]) * 1e-6  # V/um
    # low frequency, w tau << 1: the membrane insulates and takes the whole external drop, enhanced by the body's
    # depolarisation, 1 / (1 - n) E a; in-plane on an oblate body 0 < n < 1/3, so between 1 and the sphere's 1.5
    for k in (0, 1):
        assert 1.0 < jump[k] / (E[k] * a) < 1.5
    # from 1 to 10 kHz the electrode double layers, not the membrane, set the change: it follows the bulk field
    assert jump[0] / jump[1] == pytest.approx(E[0] / E[1], rel=0.05)
    # above the double layers' range the membrane is shorted ever more: |jump| falls monotonically, to almost 0
    assert np.all(np.diff(jump[2:]) < 0)
    assert jump[-1] < 0.05 * jump[2:].max()
    # and at every frequency the same order as the single-shell sphere in the same bulk field
    assert np.all((0.5 < jump / sphere) & (jump / sphere < 2.0))


def single_shell_corner(electric, a_um, n):
    """Corner frequency [Hz] of the membrane's charging for an ellipsoid of semi-axis a along the field and
    depolarisation factor n (thin membrane, media conductive): V_m = E a / (1 - n) / (1 + i w tau) with
    tau = a C (1 / sigma_in + n / ((1 - n) sigma_out)); n = 1/3 is Schwan's sphere, tau = a C (1/s_i + 1/(2 s_o)).
    (High-frequency limit: V_m -> J_n / (i w C), J_n = sigma_in E_in, E_in of the conducting ellipsoid.)"""
    tau = a_um * 1e-6 * electric["membrane_C_F_per_m2"] * (
        1 / electric["sigma_in_S_per_m"] + n / ((1 - n) * electric["sigma_out_S_per_m"]))
    return 1 / (2 * np.pi * tau)


def corners(f, g):
    """The corner frequency each sample implies under the first-order law g = g_0 / sqrt(1 + (f / f_c)^2), with
    g_0 = g(1 kHz), at the samples where g has fallen by 5 to 80 %."""
    ratio = g / g[0]
    use = (ratio < 0.95) & (ratio > 0.2)
    return f[use] / np.sqrt(ratio[use] ** -2 - 1)


def test_jump_falls_off_past_the_single_shell_corner_frequency(field_sweep):
    sweep, a = field_sweep
    electric = load_scene(ROOT / "scenes" / "rbc_field.toml", FIELD_COARSE)["electric"]
    f = np.array([s["f"] for s in sweep])
    E = np.array([s["E"] for s in sweep]) * 1e-6  # V/um: the double layers' part divided out
    g_rbc = np.array([abs(s["jump"][-1]) for s in sweep]) / (E * a)
    g_sphere = np.array([abs(s["sphere"]) for s in sweep]) / (E * a)
    # the exact sphere is Schwan's first-order law up to 1 MHz (above it the media's displacement currents,
    # w eps_out ~ sigma_out at 10 MHz, add a second relaxation)
    fc_sphere = single_shell_corner(electric, a, 1 / 3)
    low = f <= 1e6
    assert g_sphere[low] == pytest.approx(1.5 / np.sqrt(1 + (f[low] / fc_sphere) ** 2), rel=0.03)
    # The cell is no ellipsoid: the corner its samples imply drifts (measured 0.39 MHz at 0.2 MHz to 0.51 at 2 MHz),
    # but stays within 1.5x and where the first-order law puts an in-plane axis of an oblate body, 0 < n < 1/3:
    # above the sphere's corner and below the n -> 0 limit sigma_in / (2 pi a C) (2.0 MHz here).
    fc = corners(f, g_rbc)
    assert len(fc) >= 4 and fc.max() < 1.5 * fc.min()
    assert fc_sphere < fc.min() and fc.max() < single_shell_corner(electric, a, 0.0)
    # past the corner the jump falls as 1/f to within the media's own relaxation: from 1 to 2 MHz by 1.6-2x
    k = list(f).index(1e6)
    assert 1.6 < g_rbc[k] / g_rbc[k + 1] < 2.0


# ---- 8. one process and two agree on a coupled step -------------------------------------------------------------

COUPLED_COARSE = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
                  "--set", "electric.steps=1", "--set", "electric.voltage_V=1.0",
                  "--set", "field_mesh.element='P1'", "--set", "field_mesh.geometry_order=1",
                  "--set", "field_mesh.membrane_size_um=0.8", "--set", "field_mesh.max_size_um=5.0", "--quiet"]


def coupled_step(folder, ranks):
    command = [sys.executable, "-m", "coupling.run", str(ROOT / "scenes" / "electrodeformation.toml"),
               *COUPLED_COARSE, "--out", str(folder)]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks)] + command
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=ENV, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    step, = json.loads((Path(folder) / "results.json").read_text())["steps"]
    return step, np.load(Path(folder) / "state.npz")["a"]


@pytest.mark.mpi
def test_one_and_two_ranks_agree_on_a_coupled_step(tmp_path):
    serial, a1 = coupled_step(tmp_path / "one", 1)
    parallel, a2 = coupled_step(tmp_path / "two", 2)
    # two 2-rank runs are bit-identical (issue 22, item 5: PT-SCOTCH on one thread partitions alike every time;
    # with its threads the states of two runs were 2.3e-9 um apart)
    again, a3 = coupled_step(tmp_path / "two_again", 2)
    assert np.array_equal(a3, a2) and again["force_z_half_pN"] == parallel["force_z_half_pN"]
    # the field on the reference membrane is rank-independent to the Krylov tolerance (test_field_mpi)
    assert parallel["fixed_point_changes"][0] == pytest.approx(serial["fixed_point_changes"][0], rel=1e-6)
    # After that each iteration remeshes, which is discontinuous in its input: the mesher gets the net rounded to
    # 1e-3 um (coupling.fields.fem.MESH_INPUT_DECIMALS), so runs whose nets differ by the Krylov solve's
    # round-off share every mesh, but for a chance of ~1e-6 per control point and remesh that one lies on a
    # rounding boundary. Measured (issue 22, item 24): the two runs differ by 1.2e-9 um axial, 8.6e-10 um
    # transverse, 7.4e-8 pN (1.6e-9 relative) and 1.6e-9 in |a2 - a1| / |a1|, in 3 fixed-point iterations each;
    # 1e-7 relative is asserted. The polar diameter is left out, as in test_coupled: the soft mode at the
    # collapsed pole amplifies that noise.
    assert parallel["fixed_point_iterations"] == serial["fixed_point_iterations"]
    for key in ("axial_um", "transverse_um", "force_z_half_pN"):
        assert parallel[key] == pytest.approx(serial[key], rel=1e-7)
    assert np.linalg.norm(a2 - a1) <= 1e-7 * np.linalg.norm(a1)


# ---- 9. a Krylov failure stops the run with a record (issue 11, item 6) -------------------------------------------

def test_a_krylov_failure_stops_the_run_with_a_record(tmp_path, monkeypatch, capsys):
    import coupling.fields.fem
    from coupling.run import RUN_FAILED, main

    def failing(*args, **kwargs):  # what field_fem._dolfinx raises when GMRES does not converge
        raise RuntimeError("linear solver gamg did not converge (reason -3)")

    monkeypatch.setattr(coupling.fields.fem.PotentialSolver, "solve", failing)
    code = main([str(ROOT / "scenes" / "sphere_field.toml"), "--set", "field_mesh.element='P1'",
                 "--set", "field_mesh.geometry_order=1", "--set", "field_mesh.membrane_size_um=1.5",
                 "--out", str(tmp_path), "--quiet"])
    assert code == RUN_FAILED
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: field solve at load 100000 failed: linear solver gamg did not converge (reason -3)"]
    results = json.loads((tmp_path / "results.json").read_text())
    assert "did not converge" in results["stopped"] and results["steps"] == []


@pytest.mark.mpi
def test_a_bug_on_one_rank_ends_every_rank(tmp_path):
    # An exception that is neither bad input nor a stopped run, raised on rank 0 only: without MPI_Abort the other
    # rank would wait in its next collective for ever (an uncaught mesh error once left a 3 V run spinning for an
    # hour). The job must end, promptly, with a non-zero code and the traceback.
    script = tmp_path / "bug.py"
    script.write_text(
        "import sys\n"
        "from mpi4py import MPI\n"
        "import coupling.scheme, coupling.run\n"
        "def broken(*args, **kwargs):\n"
        "    if MPI.COMM_WORLD.rank == 0:\n"
        "        raise ZeroDivisionError('a bug')\n"
        "    MPI.COMM_WORLD.barrier()\n"
        "coupling.scheme.run_electric = broken\n"
        f"sys.exit(coupling.run.main(['{ROOT / 'scenes' / 'rbc_field.toml'}', '--out', '{tmp_path / 'out'}']))\n")
    done = subprocess.run(["mpirun", "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                          cwd=ROOT, env={**ENV, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert done.returncode != 0 and "ZeroDivisionError: a bug" in done.stderr, done.stderr[-2000:]
