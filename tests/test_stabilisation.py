"""The soft-mode spring of coupling.stabilisation on a linear shell with a soft mode under a load that resists that
mode (the dimples' eversion in miniature): the plain partitioned iteration flips and diverges, the spring-stiffened
one converges in a few iterations to the coupled equilibrium itself; the spring's energy, residual and tangent are
consistent, and the softest mode is the lowest eigenpair."""
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.sparse as sp

from coupling.stabilisation import SoftModeSpring, SpringProblem, softest_mode
from shell_iga.assembly import Tangent
from shell_iga.newton import solve_equilibrium

N = 12
RNG = np.random.default_rng(2)
Q, _ = np.linalg.qr(RNG.normal(size=(N, N)))
MU = np.concatenate([[0.01], np.linspace(1.0, 3.0, N - 1)])  # one soft mode, Q[:, 0]
K = Q @ np.diag(MU) @ Q.T
PHI = Q[:, 0]
ELL = -0.05  # the load's stiffness along the soft mode: it resists it, G' = ELL / MU[0] = -5
L = ELL * np.outer(PHI, PHI) + 0.005 * (lambda A: A + A.T)(RNG.normal(size=(N, N)))
Q0 = RNG.normal(size=N)


@dataclass
class LinearShell:
    """W = a K a / 2 - q . a under the frozen load q."""
    q: np.ndarray

    def energy(self, a, load):
        return 0.5 * a @ K @ a - load * self.q @ a

    def residual(self, a, load):
        return load * self.q - K @ a

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix(K), ())

    def feasible(self, a):
        return True


class Identity:
    def displacement(self, a):
        return a

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix(K), ())


def loads(x):
    return Q0 + L @ x


def partitioned(spring, iterations):
    x, changes = np.zeros(N), []
    for _ in range(iterations):
        problem = LinearShell(loads(x)) if spring is None else spring.problem(LinearShell(loads(x)), x)
        g, info = solve_equilibrium(problem, x, 1.0)
        assert info.converged
        changes.append(np.linalg.norm(g - x))
        x = g
    return x, changes


def test_plain_partitioned_iteration_flips_and_diverges():
    _, changes = partitioned(None, 8)
    assert changes[-1] > 100 * changes[0]


def test_spring_iteration_converges_to_the_coupled_equilibrium():
    spring = SoftModeSpring(step_um=1e-4)
    spring.new_step(Identity(), np.zeros(N))
    probe = spring.probe(Identity())
    c = spring.measure(probe, loads(np.zeros(N)), loads(probe))
    assert c == pytest.approx(-(PHI @ L @ PHI), rel=1e-10)  # the loads are linear: the difference is exact
    x, changes = partitioned(spring, 12)
    coupled = np.linalg.solve(K - L, Q0)  # r(x) + q(x) = 0: the equilibrium of shell and load together
    # to the inner solves' tolerance (each stops at |r| <= 1e-6 |r_0|)
    assert np.linalg.norm(x - coupled) < 2e-5 * np.linalg.norm(coupled)
    assert changes[4] < 1e-3 * changes[0]  # the other modes contract by ~0.1 an iteration (L's random part)


def test_a_load_that_helps_the_mode_gets_no_spring():
    spring = SoftModeSpring()
    spring.new_step(Identity(), np.zeros(N))
    probe = spring.probe(Identity())
    assert spring.measure(probe, np.zeros(N), 0.1 * probe) == 0.0
    problem = LinearShell(Q0)
    assert spring.problem(problem, np.zeros(N)) is problem


def test_spring_problem_derivatives_and_unloaded_fixed_point():
    spring = SpringProblem(LinearShell(Q0), RNG.normal(size=N), PHI, 0.3)
    a, h = RNG.normal(size=N), 1e-6
    fd_r = -np.array([(spring.energy(a + h * e, 1.0) - spring.energy(a - h * e, 1.0)) / (2 * h) for e in np.eye(N)])
    assert np.allclose(spring.residual(a, 1.0), fd_r, rtol=1e-6, atol=1e-8)
    fd_K = -np.column_stack([(spring.residual(a + h * e, 1.0) - spring.residual(a - h * e, 1.0)) / (2 * h)
                             for e in np.eye(N)])
    assert np.allclose(spring.tangent(a, 1.0).toarray(), fd_K, atol=1e-7)
    # at its anchor the spring carries no force: there it is the shell's own residual
    assert np.array_equal(spring.residual(spring.anchor, 1.0), LinearShell(Q0).residual(spring.anchor, 1.0))


def test_softest_mode_is_the_lowest_eigenpair_with_rank_one_terms():
    g = RNG.normal(size=N)
    tangent = Tangent(sp.csr_matrix(K), ((0.5, g),))
    mu, phi = softest_mode(tangent)
    values, vectors = np.linalg.eigh(K + 0.5 * np.outer(g, g))
    assert mu == pytest.approx(values[0], rel=1e-8)
    assert abs(phi @ vectors[:, 0]) == pytest.approx(1.0, abs=1e-8)


def test_a_stiff_mode_reuses_the_stiffness_scaled_by_the_voltage_squared():
    # loads that go with V^2 (q = V^2 (Q0 + L x)): the stiffness probed at 1 V, scaled by (2 V / 1 V)^2, is the one a
    # probe at 2 V measures; a mode far stiffer than it (mu_1 = 0.01 > 20 |l|) then needs no probe, a soft one does
    spring = SoftModeSpring(step_um=1e-4, probe_below=20.0)
    for load in (1.0, 2.0):
        spring.new_step(Identity(), np.zeros(N), load)
        probe = spring.probe(Identity())
        measured = spring.measure(probe, load ** 2 * loads(np.zeros(N)), load ** 2 * loads(probe))
    assert measured == pytest.approx(-4 * (PHI @ L @ PHI), rel=1e-10)
    weak = 1e-4 / (20 * 4 * abs(PHI @ L @ PHI))  # loads so weak that 20 |l| at 2 V is 1e-4 < mu_1 = 0.01
    stiff = SoftModeSpring(step_um=1e-4, probe_below=20.0)
    stiff.new_step(Identity(), np.zeros(N), 1.0)
    probe = stiff.probe(Identity())
    c1 = stiff.measure(probe, weak * loads(np.zeros(N)), weak * loads(probe))
    stiff.new_step(Identity(), np.zeros(N), 2.0)
    assert not stiff.wants_probe() and stiff.stiffness == pytest.approx(4 * c1, rel=1e-12)
    assert spring.wants_probe()  # the full loads: |l| at 2 V ~ 4 |ELL| = 0.2 > mu_1 / 20, measure
