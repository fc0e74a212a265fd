"""follow_load_path's predictor = "tangent" (the tweezers driver's): Euler's predictor with the last solve's
factorisation, the residual tolerance relative to the load increment's out-of-balance force, the stop at a residual
floor set by round-off, the chord step. The states it converges to are the equilibria (path independent), reached in
fewer Newton iterations than from the secant's starts."""
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import brentq

from coupling import api
from coupling.mechanics import iga_tweezers_setup
from coupling.model import newton_options
from coupling.scene import typed
from shell_iga.assembly import Tangent
from shell_iga.newton import LoadStepError, NewtonOptions, follow_load_path, lowest_eigenpairs
from test_newton import Chain, Quadratic, wlc

TIGHT = NewtonOptions(residual_rtol=1e-10, increment_rtol=1e-10)


def diameters(model, a):
    d = model.diameters(a)
    return d.axial, d.transverse, d.polar


def iterations(results):
    return [info.iterations for _, _, info in results]


def test_euler_predictor_is_the_solution_of_a_quadratic_energy():
    # r is affine in a and in the load: a + K^-1 r(a, load') is the equilibrium at load', no iteration left
    problem = Quadratic()
    results = follow_load_path(problem, np.zeros(30), [1.0, 2.0, 3.5, 5.0], options=TIGHT, predictor="tangent")
    assert iterations(results)[0] >= 1 and iterations(results)[1:] == [0, 0, 0]
    for load, a, _ in results:
        assert np.allclose(a, load * np.linalg.solve(problem.matrix(), problem.b), rtol=1e-12, atol=1e-13)


def test_the_tangent_path_reaches_the_chains_equilibria_in_fewer_iterations():
    chain, loads = Chain(), np.linspace(10.0, 160.0, 16)
    secant = follow_load_path(chain, np.zeros(2), loads, options=TIGHT)
    tangent = follow_load_path(chain, np.zeros(2), loads, options=TIGHT, predictor="tangent")
    assert sum(iterations(tangent)) < sum(iterations(secant))
    for load, a, _ in tangent:
        x_exact = brentq(lambda x: wlc(x)[1] - load, 0.0, 1 - 1e-12)
        assert np.allclose(chain.stretches(a), x_exact, rtol=1e-12)


class Floored(Quadratic):
    """The quadratic energy with a residual floor: a deterministic perturbation of norm 1e-9 at every point (the same
    a gives the same residual), as round-off of summed large terms makes, ten times the tolerance asked below."""

    def residual(self, a, load):
        noise = np.random.default_rng(abs(hash(a.tobytes())) % 2**32).normal(size=len(a))
        return super().residual(a, load) + 1e-9 * noise / np.linalg.norm(noise)


def test_a_residual_floor_above_the_tolerance_stops_the_tangent_path_at_the_equilibrium():
    problem = Floored()
    options = NewtonOptions(residual_rtol=1e-10 / np.linalg.norm(problem.b), increment_rtol=1e-9)  # 1e-10 at load 1
    with pytest.raises(LoadStepError, match="no convergence"):  # from the floor no iteration reaches 1e-10
        follow_load_path(problem, np.zeros(30), [1.0], options=options, max_cuts=0)
    (_, a, info), = follow_load_path(problem, np.zeros(30), [1.0], options=options, max_cuts=0, predictor="tangent")
    assert info.converged and info.residual_history[-1] > 1e-10
    # the floor moves the state by at most |K^-1 noise| <= 1e-9 / lambda_min(K)
    K = problem.matrix()
    assert np.linalg.norm(a - np.linalg.solve(K, problem.b)) <= 1e-9 / np.linalg.eigvalsh(K)[0]


def test_an_unknown_predictor_is_refused():
    with pytest.raises(ValueError, match="predictor"):
        follow_load_path(Chain(), np.zeros(2), [1.0], predictor="quadratic")


@pytest.fixture(scope="module")
def tweezers():
    """The default tweezers scene (traction, p = 3, 10 x 10): its model, options and 16 target loads."""
    scene = typed(api.load_scene(api.ROOT / "scenes" / "optical_tweezers.toml"))
    model = iga_tweezers_setup(scene)[0]
    return model, newton_options(scene)[0], np.linspace(0.0, 200.0, 17)[1:]


def test_the_tweezers_tangent_path_lands_on_the_equilibria_in_fewer_iterations(tweezers):
    # measured: 59 against 74 iterations; every target within 3.4e-10 um of the equilibrium (the secant's: 3.5e-8)
    model, options, loads = tweezers
    tight = NewtonOptions(residual_rtol=1e-11, increment_rtol=1e-11, max_iterations=40)
    exact = follow_load_path(model, np.zeros(model.n_dof), loads, options=tight, predictor="tangent")
    tangent = follow_load_path(model, np.zeros(model.n_dof), loads, options=options, predictor="tangent")
    secant = follow_load_path(model, np.zeros(model.n_dof), loads, options=options)
    assert sum(iterations(tangent)) < 0.85 * sum(iterations(secant))
    for (_, a, _), (_, b, _) in zip(tangent, exact):
        assert np.allclose(diameters(model, a), diameters(model, b), rtol=0, atol=1e-9)


class Fold:
    """One dof with a limit point: q_int(a) = a - a^2 rises to its maximum 1/4 at a = 1/2 (the tangent 1 - 2a is
    zero there) and no equilibrium exists above F_c = 1/4; a < 1 keeps the energy bounded below on the feasible set."""

    F_C = 0.25

    def energy(self, a, load):
        return 0.5 * a[0] ** 2 - a[0] ** 3 / 3 - load * a[0]

    def residual(self, a, load):
        return np.array([load - a[0] + a[0] ** 2])

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix([[1.0 - 2.0 * a[0]]]))

    def feasible(self, a):
        return a[0] < 1.0


def test_the_load_path_stops_at_a_limit_point_within_its_increment_floor():
    # without min_step each success creeps closer to F_c and max_cuts failures in a row never come (section 2f)
    step = 0.1
    floor = step * 2.0 ** -8
    with pytest.raises(LoadStepError, match="stalled") as stop:
        follow_load_path(Fold(), np.zeros(1), [step, 2 * step, 3 * step], max_cuts=8, predictor="tangent",
                         min_step=floor)
    assert stop.value.stalled
    assert Fold.F_C - 4 * floor < stop.value.load <= Fold.F_C  # Newton converges at the fold itself (a double root)
    a = stop.value.state[0]
    assert abs(1 - 2 * a) < 2 * np.sqrt(4 * floor)  # the tangent at the last equilibrium: sqrt(4 (F_c - F)) -> 0


def test_an_increment_floor_leaves_a_converging_path_unchanged():
    chain, loads = Chain(), np.linspace(10.0, 160.0, 16)
    plain = follow_load_path(chain, np.zeros(2), loads, options=TIGHT, predictor="tangent")
    floored = follow_load_path(chain, np.zeros(2), loads, options=TIGHT, predictor="tangent", min_step=10.0 / 256)
    assert iterations(plain) == iterations(floored)
    assert all(np.array_equal(a, b) for (_, a, _), (_, b, _) in zip(plain, floored))


def test_the_lowest_eigenpairs_are_the_dense_spectrum_s():
    problem = Quadratic()
    values, vectors = lowest_eigenpairs(problem.tangent(None, 0.0), k=3)
    dense = np.linalg.eigvalsh(problem.matrix())[:3]
    assert np.allclose(values, dense, rtol=1e-10)
    assert np.allclose(problem.matrix() @ vectors, vectors * values, atol=1e-8 * dense[-1])
