"""shell_iga.newton.minimise_energy on a two-dof snap-through with a known far branch: a bistable spring x (energy
x^4/4 - x^2/2) pulled through a linear spring y - x by a dead load F on y. Equilibria: x^3 - x = F, y = x + F; the
Hessian [[3x^2, -1], [-1, 1]] is positive definite for |x| > 1/sqrt(3), so the branch x < 0 ends in a fold at
x_c = -1/sqrt(3), F_c = 2 / (3 sqrt(3)), and past it the only minimiser is on the far branch x > 1."""
import numpy as np
import scipy.sparse as sp

from shell_iga.assembly import Tangent
from shell_iga.newton import NewtonOptions, minimise_energy

F_C = 2 / (3 * np.sqrt(3))


class BistableSpring:
    def energy(self, a, load):
        x, y = a
        return x**4 / 4 - x**2 / 2 + (y - x) ** 2 / 2 - load * y

    def residual(self, a, load):
        x, y = a
        return -np.array([x**3 - x - (y - x), (y - x) - load])

    def tangent(self, a, load):
        return Tangent(sp.csr_matrix(np.array([[3 * a[0] ** 2, -1.0], [-1.0, 1.0]])))

    def feasible(self, a):
        return True


def test_the_exact_residual_and_tangent_are_the_energy_s_derivatives():
    problem, a, h = BistableSpring(), np.array([-0.3, 0.4]), 1e-6
    unit = np.eye(2)
    gradient = [(problem.energy(a + h * e, 0.2) - problem.energy(a - h * e, 0.2)) / (2 * h) for e in unit]
    hessian = np.column_stack([(problem.residual(a - h * e, 0.2) - problem.residual(a + h * e, 0.2)) / (2 * h)
                               for e in unit])
    assert np.allclose(-problem.residual(a, 0.2), gradient, atol=1e-8)
    assert np.allclose(problem.tangent(a, 0.2).toarray(), hessian, atol=1e-8)


def test_past_the_fold_the_minimiser_jumps_to_the_far_branch_with_the_energy_falling():
    problem, options = BistableSpring(), NewtonOptions(residual_rtol=1e-12, increment_rtol=1e-12)
    # the near branch just below its fold (the last converged state of a stalled load path), the target beyond it
    load = F_C - 1e-4
    x_near = min(np.roots([1.0, 0.0, -1.0, -load]).real)
    a_stall, target = np.array([x_near, x_near + load]), 0.4
    x_far = max(np.roots([1.0, 0.0, -1.0, -target]).real)  # the one real root of x^3 - x = 0.4
    a, info = minimise_energy(problem, a_stall, target, options)
    assert info.converged
    assert np.allclose(a, [x_far, x_far + target], atol=1e-10)
    assert np.all(np.linalg.eigvalsh(problem.tangent(a, target).toarray()) > 0)  # a minimiser, not a saddle
    energies = np.array(info.energy_history)
    assert energies[0] == problem.energy(a_stall, target) and np.all(np.diff(energies) <= 1e-12)
    assert np.isclose(energies[-1], problem.energy(np.array([x_far, x_far + target]), target), rtol=0, atol=1e-14)
    assert 0 in info.step_lengths and max(info.step_lengths) > 0  # shifted steps at first, Newton's at the end


def test_a_minimiser_start_is_returned_at_once():
    problem = BistableSpring()
    a, info = minimise_energy(problem, np.array([-1.0, -1.0]), 0.0)
    assert info.converged and info.iterations == 0 and np.array_equal(a, [-1.0, -1.0])
