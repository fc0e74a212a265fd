"""The fixed-point accelerations of coupling.acceleration on maps with known fixed points (as preCICE tests its
accelerations): the plain iteration diverges where an eigenvalue of G's Jacobian is below -1, Aitken damps one
such mode, IQN-ILS solves a linear map of n unknowns in at most n + 1 iterations whatever its spectrum, and the
QR filter drops dependent secant columns."""
import numpy as np
import pytest

from coupling.acceleration import IQNILS, Aitken, Plain, make_acceleration, qr_filtered

RNG = np.random.default_rng(11)


def linear_map(eigenvalues, seed=0):
    """G(x) = A x + b with A = Q diag(eigenvalues) Q^T: fixed point (I - A)^-1 b."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(len(eigenvalues), len(eigenvalues))))
    A = Q @ np.diag(eigenvalues) @ Q.T
    b = rng.normal(size=len(eigenvalues))
    return (lambda x: A @ x + b), np.linalg.solve(np.eye(len(b)) - A, b)


def iterate(acceleration, G, x0, n, converged=True):
    """Residual norms |G(x_j) - x_j| over n iterations of one attempt; converged: the fixed point accepts it (as
    coupling.electric does once the change is below the tolerance), else it is an attempt that failed."""
    x, norms = x0, []
    acceleration.new_step()
    for _ in range(n):
        g = G(x)
        norms.append(np.linalg.norm(g - x))
        x = acceleration.next(x, g)
    if converged:
        acceleration.step_converged()
    return x, norms


def test_plain_iteration_diverges_beyond_minus_one():
    G, _ = linear_map([-1.5, 0.3, 0.1])
    _, norms = iterate(Plain(), G, np.zeros(3), 20)
    assert norms[-1] > 100 * norms[0]


def test_aitken_converges_on_one_flipping_mode():
    G, fixed = linear_map([-3.0, 0.0, 0.0])
    x, norms = iterate(Aitken(), G, np.zeros(3), 25)
    assert np.linalg.norm(x - fixed) < 1e-8 * np.linalg.norm(fixed)


@pytest.mark.parametrize("eigenvalues", [[-5.0, -1.2, 0.3, 0.9, 0.0, 0.5], [2.0, -3.0, 0.7, 0.1, -0.4, 1.5]])
def test_iqn_ils_solves_a_linear_map_in_n_plus_one_iterations(eigenvalues):
    # a secant method on an affine map: after n independent differences V, W span everything, and the least
    # squares step is the exact Newton step (I - A)^-1 r: this holds even for eigenvalues > 1 (plain diverges)
    n = len(eigenvalues)
    G, fixed = linear_map(eigenvalues, seed=3)
    x, norms = iterate(IQNILS(reuse=0, filter_eps=1e-12), G, np.zeros(n), n + 2)
    assert norms[n + 1] < 1e-8 * norms[0]


def test_iqn_ils_reuses_the_secants_of_earlier_steps():
    # the same Jacobian, another right-hand side (the next voltage): the kept columns give the Newton step at once
    n = 5
    G, _ = linear_map([-4.0, -2.0, 0.5, 0.2, 0.0], seed=5)
    iqn = IQNILS(reuse=1, filter_eps=1e-12)
    iterate(iqn, G, np.zeros(n), n + 2)
    shift = RNG.normal(size=n)
    G2 = lambda x: G(x) + shift  # noqa: E731
    _, norms = iterate(iqn, G2, np.zeros(n), 3)
    assert norms[1] < 1e-6 * norms[0]
    _, cold = iterate(IQNILS(reuse=0), G2, np.zeros(n), 3)
    assert cold[1] > 1e-2 * cold[0]


def test_iqn_ils_keeps_only_converged_steps_secants():
    # a failed attempt (cut: a voltage increment too large, here another Jacobian) must neither serve later steps
    # nor displace the converged step's secants: the next step on the converged step's Jacobian then lands at once
    n = 5
    G, _ = linear_map([-4.0, -2.0, 0.5, 0.2, 0.0], seed=5)
    far, _ = linear_map([3.0, -6.0, 0.9, 0.4, -0.7], seed=8)
    iqn = IQNILS(reuse=1, filter_eps=1e-12)
    iterate(iqn, G, np.zeros(n), n + 2)
    iterate(iqn, far, np.zeros(n), n + 2, converged=False)
    shift = RNG.normal(size=n)
    _, norms = iterate(iqn, lambda x: G(x) + shift, np.zeros(n), 3)
    assert norms[1] < 1e-6 * norms[0]


def test_map_changed_takes_no_difference_across_the_change():
    iqn = IQNILS(reuse=0)
    iqn.new_step()
    iqn.next(np.zeros(2), np.ones(2))
    iqn.map_changed()
    iqn.next(np.ones(2), np.array([1.5, 0.5]))
    assert iqn.V == [] and iqn.W == []


def test_qr_filter_drops_dependent_columns_and_factorises_the_rest():
    a, b = RNG.normal(size=8), RNG.normal(size=8)
    V = np.column_stack([a, b, a + 1e-6 * RNG.normal(size=8), 2 * a - b])
    Q, R, keep = qr_filtered(V, 1e-3)
    assert keep == [0, 1]
    assert np.allclose(Q @ R, V[:, keep]) and np.allclose(Q.T @ Q, np.eye(2))
    assert np.allclose(np.tril(R, -1), 0.0)


def test_unknown_acceleration_is_named():
    with pytest.raises(ValueError, match="broyden"):
        make_acceleration("broyden")


def test_iqn_ils_restored_from_its_saved_arrays_continues_as_the_original():
    # a resumed run must take the uninterrupted run's path: the reused secants travel in state.npz
    G, _ = linear_map([-4.0, -2.0, 0.5, 0.2, 0.0], seed=5)
    original = IQNILS(reuse=2)
    for shift in (0.0, 1.0):
        iterate(original, lambda x, s=shift: G(x) + s, np.zeros(5), 4)
    saved = {k: np.array(v) for k, v in original.saved().items()}
    resumed = IQNILS(reuse=2)
    resumed.restore(saved)
    x = RNG.normal(size=5)
    for acceleration in (original, resumed):
        acceleration.new_step()
    assert np.array_equal(original.next(x, G(x)), resumed.next(x, G(x)))
    assert Aitken().saved() == {} and Plain().saved() == {}
