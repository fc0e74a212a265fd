"""Assembled W_int, q_int (eq. 34) and K_int (A.1) on the RBC octant: consistency by finite differences, symmetry,
objectivity, equilibrium of the unloaded reference, and the octant's share of the volume penalty."""
import dataclasses
import os
import time
import warnings

import numpy as np
import pytest

from shell_iga.assembly import TERMS, THREADS_ENV, ShellEnergy, default_threads
from shell_iga.constitutive import PARAMETER_SETS
from shell_iga.geometry import rbc_octant, sphere_octant
from shell_iga.quadrature import gauss_quadrature
from shell_iga.symmetry import symmetry_reduction

SET1 = PARAMETER_SETS["set1"]
CASES = [(t,) for t in TERMS] + [TERMS]
IDS = list(TERMS) + ["all"]


@pytest.fixture(scope="module")
def rbc():
    surface, _ = rbc_octant(3, 8)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1)
    rng = np.random.default_rng(7)
    x = X + 0.004 * rng.standard_normal(X.shape)
    return quad, X, x


def central(f, h):
    """Fourth-order central difference of t -> f(t) at t = 0."""
    return (8 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12 * h)


def rotation(rng):
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


@pytest.mark.parametrize("terms", CASES, ids=IDS)
def test_residual_and_tangent_by_finite_differences(rbc, terms):
    quad, X, x = rbc
    shell = ShellEnergy(quad, X, SET1, terms, copies=8)
    assert shell.max_stretch_ratio(x) < 0.8
    q_int, K = shell.residual_and_tangent(x)
    rng = np.random.default_rng(8)
    for _ in range(2):
        d = rng.standard_normal(x.shape)
        slope = central(lambda t: shell.energy(x + t * d), 1e-5)
        assert slope == pytest.approx(q_int @ d, rel=1e-6)
        dq = central(lambda t: shell.residual(x + t * d), 1e-5)
        assert np.linalg.norm(dq - K.matvec(d)) <= 1e-6 * np.linalg.norm(K.matvec(d))
    assert np.allclose(shell.residual(x), q_int, rtol=0, atol=1e-14 * np.abs(q_int).max())


@pytest.mark.parametrize("terms", CASES, ids=IDS)
def test_tangent_is_symmetric(rbc, terms):
    quad, X, x = rbc
    K = ShellEnergy(quad, X, SET1, terms, copies=8).tangent(x)
    asym = abs(K.sparse - K.sparse.T).max()
    assert asym <= 1e-13 * abs(K.sparse).max()
    dense = K.toarray()
    y = np.random.default_rng(9).standard_normal(x.shape)
    assert np.allclose(dense @ y, K.matvec(y), rtol=1e-12, atol=1e-12 * np.abs(dense @ y).max())


@pytest.mark.parametrize("terms", CASES, ids=IDS)
def test_energy_is_objective(rbc, terms):
    """W(Q x + t) = W(x); the volume term needs t = 0 (v is measured from the origin on an open patch)."""
    quad, X, x = rbc
    shell = ShellEnergy(quad, X, SET1, terms, copies=8)
    rng = np.random.default_rng(10)
    Q = rotation(rng)
    t = np.zeros(3) if "volume" in terms else rng.standard_normal(3)
    moved = x.reshape(-1, 3) @ Q.T + t
    assert shell.energy(moved) == pytest.approx(shell.energy(x), rel=1e-11)
    # the forces rotate with the body
    assert np.allclose(shell.residual(moved).reshape(-1, 3), shell.residual(x).reshape(-1, 3) @ Q.T,
                       rtol=0, atol=1e-10 * np.abs(shell.residual(x)).max())


@pytest.mark.parametrize("terms", CASES, ids=IDS)
@pytest.mark.parametrize("links_per_triangle", [1.5, 3.0])
def test_reference_is_in_equilibrium(rbc, terms, links_per_triangle):
    """q_int(X) = 0 with the stress-free plaquette constant; compared with the forces of a 1 % inflation."""
    quad, X, _ = rbc
    params = dataclasses.replace(SET1, links_per_triangle=links_per_triangle)
    shell = ShellEnergy(quad, X, params, terms, copies=8)
    assert np.linalg.norm(shell.residual(X)) <= 1e-9 * np.linalg.norm(shell.residual(1.01 * X))
    assert shell.energy(X) == pytest.approx(shell.energies(X).get("membrane", 0.0), abs=1e-12)


def test_octant_volume_penalty_is_an_eighth():
    """Sphere octant inflated by c: W_v(octant) = (1/8) k_v (v - V)^2 / (2 V) of the full cell, k_v = 1.34e8 kT / V."""
    R, c = 3.0, 1.01
    surface = sphere_octant(R, 3, 12)
    X = surface.control_points.reshape(-1)
    shell = ShellEnergy(gauss_quadrature(surface), X, SET1, ("volume",), copies=8)
    V = 4.0 / 3.0 * np.pi * R ** 3
    k_v = 1.34e8 * SET1.k_B_T / V
    assert shell.reference_volume == pytest.approx(V / 8, rel=1e-12)
    assert shell.k_v == pytest.approx(k_v, rel=1e-12)
    assert shell.energy(c * X) == pytest.approx(k_v * ((c ** 3 - 1) * V) ** 2 / (2 * V) / 8, rel=1e-9)
    assert shell.volume(c * X) == pytest.approx(c ** 3 * V / 8, rel=1e-12)
    # p = dW_v/dv (eq. 25) with the octant's v and V
    assert shell.pressure(c * X) == pytest.approx(k_v * (c ** 3 - 1), rel=1e-9)


def test_stretch_ratio_and_contour_length():
    surface = sphere_octant(2.0, 3, 8)
    X = surface.control_points.reshape(-1)
    shell = ShellEnergy(gauss_quadrature(surface), X, SET1, ("membrane",))
    assert shell.max_stretch_ratio(1.5 * X) == pytest.approx(1.5 * SET1.x_0, rel=1e-12)
    beyond = 1.05 / SET1.x_0
    assert shell.max_stretch_ratio(beyond * X) > 1.0
    assert shell.energy(beyond * X) == np.inf
    assert np.all(np.isnan(shell.residual(beyond * X)))


def test_bad_input(rbc):
    quad, X, _ = rbc
    with pytest.raises(ValueError, match="terms"):
        ShellEnergy(quad, X, SET1, ("membrane", "shear"))
    with pytest.raises(ValueError, match="copies"):
        ShellEnergy(quad, X, SET1, ("volume",), copies=0)
    with pytest.raises(ValueError, match="x_ctrl"):
        ShellEnergy(quad, X, SET1, ("area",)).residual(X[:-3])


@pytest.mark.slow
def test_speed_p3_24x24():
    """Residual and tangent of all terms for p = 3 and 24 x 24 control points (the paper's Figure 5 net), in CPU
    time so that other jobs on the machine do not count."""
    surface, _ = rbc_octant(3, 24)
    X = surface.control_points.reshape(-1)
    shell = ShellEnergy(gauss_quadrature(surface), X, SET1, TERMS, copies=8)
    x = X + 1e-3 * np.random.default_rng(0).standard_normal(X.shape)
    shell.residual_and_tangent(x)
    times = []
    for _ in range(5):
        start = time.process_time()
        shell.residual_and_tangent(x)
        times.append(time.process_time() - start)
    assert min(times) < 0.3


@pytest.fixture(scope="module")
def net24():
    """The coupled default's net (p = 3, 24 x 24: two element blocks) at a deformed state, its symmetry T."""
    surface, _ = rbc_octant(3, 24)
    X = surface.control_points.reshape(-1)
    T = symmetry_reduction(*surface.shape, surface.control_points).tocsr()
    x = X + T @ (5e-3 * np.random.default_rng(11).standard_normal(T.shape[1]))
    return gauss_quadrature(surface), X, x, T


def test_two_threads_give_the_one_thread_results_bit_for_bit(net24):
    """Each block's element matrices are computed on their own (on the second thread) and all are scattered on the
    calling thread in one order, so the energy, q_int and K_int (full and reduced, sparse and rank-one parts) of two
    threads are the one thread's, bit for bit: a run's path must not depend on the thread count."""
    quad, X, x, T = net24
    one, two = (ShellEnergy(quad, X, SET1, TERMS, copies=8, threads=n) for n in (1, 2))
    assert len(two._chunks) == 2 and np.isfinite(one.energy(x))
    assert one.energy(x) == two.energy(x) and one.max_stretch_ratio(x) == two.max_stretch_ratio(x)
    assert np.array_equal(one.residual(x), two.residual(x))
    for reduction in (None, one.reduction(T)):
        (q1, K1), (q2, K2) = (s.residual_and_tangent(x, reduction=reduction) for s in (one, two))
        assert np.array_equal(q1, q2)
        assert np.array_equal(K1.sparse.indptr, K2.sparse.indptr)
        assert np.array_equal(K1.sparse.indices, K2.sparse.indices)
        assert np.array_equal(K1.sparse.data, K2.sparse.data)
        ((c1, v1),), ((c2, v2),) = K1.rank_one, K2.rank_one
        assert c1 == c2 and np.array_equal(v1, v2)


def test_the_callers_numpy_error_state_holds_in_the_threads(net24):
    """numpy's error state is per thread: the second thread's products run under the caller's (newton evaluates
    trial points under errstate(all="ignore")), and a raise reaches the caller as from one thread."""
    quad, X, x, _ = net24
    shell = ShellEnergy(quad, X, SET1, TERMS, copies=8, threads=2)
    collapsed = 0.0 * x  # every point at the origin: a = 0, 0 / 0 in the integrands
    with np.errstate(all="raise"), pytest.raises(FloatingPointError):
        shell.residual_and_tangent(collapsed)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("error")
        shell.residual_and_tangent(collapsed)


def test_thread_count_from_the_environment(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "3")
    assert default_threads() == 3
    monkeypatch.setenv(THREADS_ENV, "0")
    with pytest.raises(ValueError, match=THREADS_ENV):
        default_threads()
    monkeypatch.delenv(THREADS_ENV)
    assert default_threads() == (2 if len(os.sched_getaffinity(0)) >= 2 else 1)
