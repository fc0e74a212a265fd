"""Arc-length continuation through a limit point on a 2-dof snap-through with a known path."""
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import brentq

from shell_iga.arclength import continue_past_limit
from shell_iga.newton import BandOrdering, NewtonOptions, follow_load_path


class SnapThrough:
    """W(u, v) = F(u) + k/2 (v - c u)^2 - load u with F' = f(u) = u^3/3 - u^2 + 3u/4: equilibria v = c u, f(u) = load.
    f' = (u - 1/2)(u - 3/2): the load rises to the limit load f(1/2) = 1/6, falls to f(3/2) = 0 (the tangent
    indefinite between) and rises again; past 1/6 the only equilibrium lies on the far branch u > 3/2."""

    k, c = 2.0, 0.7

    @staticmethod
    def f(u):
        return u**3 / 3 - u**2 + 0.75 * u

    def energy(self, a, load):
        u, v = a
        return u**4 / 12 - u**3 / 3 + 0.375 * u**2 + 0.5 * self.k * (v - self.c * u) ** 2 - load * u

    def residual(self, a, load):
        u, v = a
        spring = self.k * (v - self.c * u)
        return np.array([load - self.f(u) + self.c * spring, -spring])

    def tangent(self, a, load):
        u = a[0]
        K = np.array([[(u - 0.5) * (u - 1.5) + self.k * self.c**2, -self.k * self.c], [-self.k * self.c, self.k]])
        # banded: Cholesky where K is positive definite, banded LU on the unstable branch
        return SimpleNamespace(sparse=sp.csr_matrix(K), rank_one=[], ordering=BandOrdering(np.arange(2)))

    def feasible(self, a):
        return True


def near_branch(load):
    u = brentq(lambda u: SnapThrough.f(u) - load, 0.0, 0.5, xtol=1e-15)
    return np.array([u, SnapThrough.c * u])


def far_branch(load):
    u = brentq(lambda u: SnapThrough.f(u) - load, 1.5, 4.0, xtol=1e-15)
    return np.array([u, SnapThrough.c * u])


def test_arc_length_passes_the_limit_point_to_the_far_branch():
    problem = SnapThrough()
    options = NewtonOptions(residual_rtol=1e-10, residual_atol=1e-14)
    # two equilibria on the near branch below the limit load, as load control leaves them (on this 2-dof
    # problem Newton's energy line search at 0.2 finds the far branch by itself; the shell's does not)
    near, previous = near_branch(0.165), (0.15, near_branch(0.15))
    path = []
    a, info = continue_past_limit(problem, near, 0.165, previous, 0.2, options=options, path=path)
    assert np.allclose(a, far_branch(0.2), rtol=0, atol=1e-13)
    # every state on the path is an equilibrium, some on the unstable branch (f' < 0): the path went through the fold
    loads_on_path = np.array([load for load, _ in path])
    u = np.array([state[0] for _, state in path])
    assert np.abs(loads_on_path - problem.f(u)).max() < 1e-12
    assert np.abs(np.array([state[1] for _, state in path]) - problem.c * u).max() < 1e-12
    assert np.any((u > 0.5) & (u < 1.5))
    # the limit load f(1/2) = 1/6 and the foot of the snap-back f(3/2) = 0 within the path's resolution: the sampled
    # extremes, |load(s) - extreme| = O(ds^2) with ds at most MAX_GROWTH times the first
    assert 0 <= 1 / 6 - info.limit_load < 5e-3
    assert 0 <= info.lowest_load < 5e-2
    assert info.steps == len(path) + 1
    # load control from there goes on along the far branch
    (_, a_next, _), = follow_load_path(problem, a, [0.3], options=options, load0=0.2)
    assert np.allclose(a_next, far_branch(0.3), rtol=0, atol=1e-13)


def test_arc_length_needs_a_previous_state():
    problem = SnapThrough()
    with pytest.raises(ValueError, match="previous"):
        continue_past_limit(problem, np.zeros(2), 0.0, (0.0, np.zeros(2)), 0.2)
