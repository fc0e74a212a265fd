"""Newton, line search, Sherman-Morrison solve and load stepping on toy problems with known solutions."""
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import brentq

from shell_iga.newton import (LoadStepError, NewtonOptions, PseudoTransientOptions, TangentSolver, _Homotopy,
                              follow_load_path, solve_equilibrium, solve_pseudo_transient, solve_with_homotopy)


@dataclass(frozen=True)
class Tangent:
    sparse: object
    rank_one: list


def wlc(x):
    """WLC link energy (eq. 16) with L_max / L_0 = 1 and unit prefactor, and its two derivatives."""
    w = (3 * x**2 - 2 * x**3) / (1 - x)
    dw = (6 * x - 9 * x**2 + 4 * x**3) / (1 - x) ** 2
    ddw = (6 - 12 * x + 12 * x**2 - 4 * x**3) / (1 - x) ** 3
    return w, dw, ddw


class Quadratic:
    """E = a.A a / 2 - load b.a with A = S + c g g^T: the exact solution is load A^-1 b."""

    def __init__(self, n=30, seed=0):
        rng = np.random.default_rng(seed)
        M = sp.random(n, n, density=0.2, random_state=seed)
        self.S = (M @ M.T + sp.identity(n) * n).tocsr()
        self.g = rng.normal(size=n)
        self.c = 3.0
        self.b = rng.normal(size=n)

    def matrix(self):
        return self.S.toarray() + self.c * np.outer(self.g, self.g)

    def energy(self, a, load):
        return 0.5 * a @ (self.S @ a) + 0.5 * self.c * (self.g @ a) ** 2 - load * self.b @ a

    def residual(self, a, load):
        return load * self.b - self.S @ a - self.c * (self.g @ a) * self.g

    def tangent(self, a, load):
        return Tangent(self.S, [(self.c, self.g)])

    def feasible(self, a):
        return True


class Chain:
    """Two WLC links in series pulled at the free end by `load`: stretches x1 = a1, x2 = a2 - a1 < 1.

    Equilibrium: w'(x1) = w'(x2) = load. energy() refuses infeasible points, so any evaluation outside the
    domain fails the test.
    """
    B = np.array([[1.0, 0.0], [-1.0, 1.0]])

    def stretches(self, a):
        return self.B @ a

    def feasible(self, a):
        return bool(np.all(self.stretches(a) < 1))

    def energy(self, a, load):
        assert self.feasible(a), f"energy evaluated outside the WLC domain at {a}"
        return wlc(self.stretches(a))[0].sum() - load * a[1]

    def residual(self, a, load):
        return np.array([0.0, load]) - self.B.T @ wlc(self.stretches(a))[1]

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix(self.B.T @ np.diag(wlc(self.stretches(a))[2]) @ self.B), [])


class LimitLoad:
    """E = log cosh a - load a: equilibrium tanh a = load exists only for load < 1."""

    def energy(self, a, load):
        return float(np.log(np.cosh(a[0])) - load * a[0])

    def residual(self, a, load):
        return np.array([load - np.tanh(a[0])])

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix([[1 - np.tanh(a[0]) ** 2]]), [])

    def feasible(self, a):
        return True


def test_chain_derivatives_match_finite_differences():
    chain, a, h = Chain(), np.array([0.3, 0.7]), 1e-6
    fd_r = -np.array([(chain.energy(a + h * e, 2.0) - chain.energy(a - h * e, 2.0)) / (2 * h) for e in np.eye(2)])
    fd_K = -np.column_stack([(chain.residual(a + h * e, 2.0) - chain.residual(a - h * e, 2.0)) / (2 * h)
                             for e in np.eye(2)])
    assert np.allclose(chain.residual(a, 2.0), fd_r, rtol=1e-7)
    assert np.allclose(chain.tangent(a, 2.0).sparse.toarray(), fd_K, rtol=1e-7)


@pytest.mark.parametrize("coefficients", [[3.0], [2.0, -0.5], [0.0, 1.0, 4.0]])
def test_sherman_morrison_equals_dense_solve(coefficients):
    rng = np.random.default_rng(1)
    n = 40
    S = Quadratic(n).S
    vectors = [rng.normal(size=n) for _ in coefficients]
    dense = S.toarray() + sum(c * np.outer(v, v) for c, v in zip(coefficients, vectors))
    b = rng.normal(size=n)
    x = TangentSolver(Tangent(S, list(zip(coefficients, vectors)))).solve(b)
    assert np.allclose(x, np.linalg.solve(dense, b), rtol=1e-11, atol=1e-13)


def test_quadratic_converges_in_one_iteration():
    problem = Quadratic()
    a, info = solve_equilibrium(problem, np.zeros(30), 2.5)
    assert info.converged and info.iterations == 1 and info.step_lengths == (1.0,)
    assert np.allclose(a, np.linalg.solve(problem.matrix(), 2.5 * problem.b), rtol=1e-12)
    assert info.energy_history[1] < info.energy_history[0]


def test_line_search_keeps_the_wlc_chain_feasible():
    chain, load = Chain(), 200.0
    full_step = np.linalg.solve(chain.tangent(np.zeros(2), load).sparse.toarray(), chain.residual(np.zeros(2), load))
    assert not chain.feasible(full_step), "the test needs a full Newton step that leaves the domain"
    a, info = solve_equilibrium(chain, np.zeros(2), load, NewtonOptions(residual_rtol=1e-10, increment_rtol=1e-10))
    x_exact = brentq(lambda x: wlc(x)[1] - load, 0.0, 1 - 1e-12)
    assert info.converged and min(info.step_lengths) < 1
    assert np.allclose(chain.stretches(a), x_exact, rtol=1e-10)
    assert np.all(np.diff(info.energy_history) <= 1e-12 * abs(info.energy_history[-1]))
    # quadratic convergence at the end (consistent tangent): r_{k+1} / r_k^2 settles to a constant
    r = np.array([x for x in info.residual_history if x > 0])
    c = r[-3:] / r[-4:-1] ** 2
    assert max(c) < 2 * min(c)


def test_non_finite_trial_is_rejected_not_returned():
    class NanBeyond(Chain):
        def energy(self, a, load):
            return np.nan if a[1] > 0.5 else super().energy(a, load)

    a, info = solve_equilibrium(NanBeyond(), np.zeros(2), 0.5)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(info.energy_history))


def test_failure_returns_the_start_unchanged():
    a, info = solve_equilibrium(LimitLoad(), np.array([0.2]), 1.5, NewtonOptions(max_iterations=10))
    assert not info.converged and info.reason and a[0] == 0.2


def test_load_path_calls_on_step_with_converged_targets():
    chain, seen = Chain(), []
    loads = np.linspace(10.0, 160.0, 16)
    results = follow_load_path(chain, np.zeros(2), loads, lambda load, a, info: seen.append((load, a.copy())),
                               options=NewtonOptions(residual_rtol=1e-10, increment_rtol=1e-10))
    assert [load for load, _ in seen] == list(loads) and len(results) == 16
    for load, a in seen:
        x_exact = brentq(lambda x: wlc(x)[1] - load, 0.0, 1 - 1e-12)
        assert np.allclose(chain.stretches(a), x_exact, rtol=1e-9)


def test_step_cutting_recovers_from_a_failed_increment():
    # one Newton iteration per solve: a single jump to tanh a = 0.95 fails, halved increments succeed
    options = NewtonOptions(max_iterations=4)
    results = follow_load_path(LimitLoad(), np.zeros(1), [0.95], options=options)
    assert np.isclose(np.tanh(results[-1][1][0]), 0.95, rtol=1e-8)
    assert solve_equilibrium(LimitLoad(), np.zeros(1), 0.95, options)[1].converged is False


def test_unreachable_load_names_the_last_converged_load():
    seen = []
    with pytest.raises(LoadStepError) as error:
        follow_load_path(LimitLoad(), np.zeros(1), [0.5, 0.9, 1.5], lambda load, a, info: seen.append(load),
                         options=NewtonOptions(max_iterations=15, residual_rtol=1e-12, residual_atol=1e-14),
                         max_cuts=6)
    assert seen == [0.5, 0.9]
    assert 0.9 <= error.value.load < 1.0
    assert f"last converged load {error.value.load:g}" in str(error.value)
    assert np.isclose(np.tanh(error.value.state[0]), error.value.load)


@pytest.mark.parametrize("kwargs", [{"residual_rtol": 0.0}, {"backtrack": 1.0}, {"max_iterations": 0}])
def test_bad_options_raise(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        NewtonOptions(**kwargs)


def test_infeasible_start_raises():
    with pytest.raises(ValueError, match="a0"):
        solve_equilibrium(Chain(), np.array([2.0, 3.0]), 1.0)


def test_homotopy_energy_and_residual_agree_and_interpolate():
    # r_t = -dE_t/da (so the line search is consistent), r_0(a0) = 0 and r_1 the original residual
    chain, a0, a, h = Chain(), np.array([0.2, 0.5]), np.array([0.3, 0.7]), 1e-6
    homotopy = _Homotopy(chain, a0, 2.0)
    for t in (0.0, 0.4, 1.0):
        fd = -np.array([(homotopy.energy(a + h * e, t) - homotopy.energy(a - h * e, t)) / (2 * h) for e in np.eye(2)])
        assert np.allclose(homotopy.residual(a, t), fd, rtol=1e-7)
    assert np.allclose(homotopy.residual(a0, 0.0), 0.0, atol=1e-15)
    assert np.array_equal(homotopy.residual(a, 1.0), chain.residual(a, 2.0))


def test_homotopy_gives_up_with_the_start_and_a_reason():
    a, info = solve_with_homotopy(LimitLoad(), np.array([0.0]), 1.5, NewtonOptions(max_iterations=5), max_cuts=2)
    assert not info.converged and a[0] == 0.0 and "homotopy" in info.reason


class Fold:
    """E = a^4 / 4 - a^2 / 2 - load a: a double well whose left equilibrium disappears at the fold load
    2 / (3 sqrt 3); beyond it the only equilibrium is on the right branch, a^3 - a = load."""

    def energy(self, a, load):
        return float(a[0] ** 4 / 4 - a[0] ** 2 / 2 - load * a[0])

    def residual(self, a, load):
        return np.array([load - a[0] ** 3 + a[0]])

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix([[3 * a[0] ** 2 - 1]]), [])

    def feasible(self, a):
        return True


def test_pseudo_transient_crosses_a_fold_to_the_far_equilibrium():
    # from the left well at a load past its fold: the drag-weighted descent has only the right branch to go to
    load = 0.5
    a, info = solve_pseudo_transient(Fold(), np.array([-1.0]), load, sp.identity(1, format="csr"))
    assert info.converged
    assert a[0] == pytest.approx(brentq(lambda t: t ** 3 - t - load, 1.0, 2.0), rel=1e-7)
    assert info.iterations < 60


def test_pseudo_transient_matches_newton_where_both_converge():
    problem = Quadratic()
    a_newton, _ = solve_equilibrium(problem, np.zeros(30), 1.0)
    a, info = solve_pseudo_transient(problem, np.zeros(30), 1.0, sp.identity(30, format="csr"))
    # both stop at |r| <= 1e-6 |r_0|: they differ by K^-1 times that
    assert info.converged and np.allclose(a, a_newton, rtol=1e-5, atol=1e-8)


def test_pseudo_transient_gives_up_with_the_start_and_a_reason():
    a, info = solve_pseudo_transient(LimitLoad(), np.array([0.0]), 1.5, sp.identity(1, format="csr"),
                                     pt=PseudoTransientOptions(max_iterations=10))
    assert not info.converged and a[0] == 0.0 and "pseudo-transient" in info.reason


@pytest.mark.parametrize("shift, method", [(0.0, "cholesky"), (3.0, "lu")])
def test_the_banded_solve_under_an_ordering_equals_the_dense_solve(shift, method):
    """A symmetric matrix that is banded only under a permutation: TangentSolver with that ordering factorises the
    band (Cholesky when positive definite, LU when the shift makes it indefinite) and solves K x = b, with a rank-one
    part, as the dense solve does."""
    from shell_iga.assembly import Tangent as ShellTangent

    rng = np.random.default_rng(3)
    n, width = 60, 4
    band = sp.diags([rng.normal(size=n - k) for k in range(1, width + 1)], list(range(1, width + 1)))
    S = (band + band.T + sp.identity(n) * 2.0 * width).toarray() - shift * np.eye(n)
    assert (np.linalg.eigvalsh(S).min() > 0) == (shift == 0.0)
    order = rng.permutation(n)  # the band's row i is the matrix's dof order[i]
    K = np.empty_like(S)
    K[np.ix_(order, order)] = S
    g, b = rng.normal(size=n), rng.normal(size=n)
    solver = TangentSolver(ShellTangent(sp.csr_matrix(K), ((0.7, g),), order))
    assert solver.method == method
    assert np.allclose(solver.solve(b), np.linalg.solve(K + 0.7 * np.outer(g, g), b), rtol=1e-11, atol=1e-12)
    assert TangentSolver(ShellTangent(sp.csr_matrix(K), ((0.7, g),))).method == "superlu"  # no ordering
