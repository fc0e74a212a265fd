"""The reduced octant model: derivatives against finite differences, the stress-free reference, the diameters of the
reference cell and the optical-tweezers load path of Section 5.1."""
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from shell_iga.constitutive import PARAMETER_SETS
from shell_iga.geometry import RBC_RADIUS, evans_fung_profile, rbc_octant
from shell_iga.model import ShellModel, tweezers_model
from shell_iga.newton import follow_load_path, solve_equilibrium

SET1 = PARAMETER_SETS["set1"]


@pytest.fixture(scope="module")
def surface():
    return rbc_octant(3, 8)[0]


@pytest.fixture(scope="module")
def model(surface):
    return tweezers_model(surface, SET1)


@pytest.fixture(scope="module")
def deformed(model):
    """A feasible deformed state: 2 % random control-point perturbations of the octant's size."""
    a = 0.02 * np.random.default_rng(3).normal(size=model.n_dof)
    assert model.feasible(a)
    return a


def test_reduced_residual_is_minus_the_energy_gradient(model, deformed):
    h, load = 1e-6, 40.0
    rng = np.random.default_rng(4)
    for d in rng.normal(size=(4, model.n_dof)):
        fd = (model.energy(deformed + h * d, load) - model.energy(deformed - h * d, load)) / (2 * h)
        assert -model.residual(deformed, load) @ d == pytest.approx(fd, rel=1e-6)


def test_reduced_tangent_is_the_residual_derivative(model, deformed):
    h, load = 1e-6, 40.0
    K = model.tangent(deformed, load)
    for d in np.random.default_rng(5).normal(size=(3, model.n_dof)):
        fd = -(model.residual(deformed + h * d, load) - model.residual(deformed - h * d, load)) / (2 * h)
        Kd = K.sparse @ d + sum(c * v * (v @ d) for c, v in K.rank_one)
        assert np.linalg.norm(Kd - fd) < 1e-6 * np.linalg.norm(fd)


def test_reduced_tangent_is_symmetric(model, deformed):
    K = model.tangent(deformed, 0.0).sparse
    assert abs(K - K.T).max() <= 1e-12 * abs(K).max()


def test_reduced_tangent_is_t_transpose_k_t(model, deformed):
    x = model.X + model.displacement(deformed)
    K_full = model.shell.tangent(x)
    K = model.tangent(deformed, 0.0)
    assert abs(K.sparse - model.T.T @ K_full.sparse @ model.T).max() <= 1e-13 * abs(K.sparse).max()
    for (c, v), (c_full, v_full) in zip(K.rank_one, K_full.rank_one):
        assert c == c_full and np.array_equal(v, model.T.T @ v_full)


def test_the_tangent_is_banded_in_the_nets_row_order(model, deformed):
    """An element couples the p + 1 rows of control points it spans, so under the model's ordering (the reduced
    dofs by the first control point they move, row by row) K_ij = 0 beyond 3 ((p + 1) n_v) - 1 of the diagonal, and
    the Newton solve at a strained state factorises that band."""
    from shell_iga.newton import TangentSolver

    tangent = model.tangent(deformed, 40.0)
    rank = np.empty(model.n_dof, dtype=int)
    rank[tangent.ordering.order] = np.arange(model.n_dof)
    K = tangent.sparse.tocoo()
    p, n_v = model.surface.degree[0], model.surface.shape[1]
    assert np.abs(rank[K.row] - rank[K.col]).max() < 3 * (p + 1) * n_v
    assert TangentSolver(tangent).method in ("cholesky", "lu")


def test_another_load_pattern_shares_the_energy(model, deformed):
    q = np.random.default_rng(6).normal(size=model.load_pattern.shape)
    other = model.with_load_pattern(q)
    assert other.energy(deformed, 0.0) == model.energy(deformed, 0.0)
    assert other.energy(deformed, 0.0) - other.energy(deformed, 2.0) == pytest.approx(
        2.0 * q @ model.displacement(deformed), rel=1e-10)
    assert np.array_equal(model.reduced_load, model.T.T @ model.load_pattern)


def test_reduced_load_is_the_work_conjugate_of_a(model, deformed):
    # W_ext = load q_ext . T a, with q_ext the octant's quarter of the bead force along +z
    assert model.load_pattern.reshape(-1, 3)[:, 2].sum() == pytest.approx(0.25, rel=1e-14)
    work = model.energy(deformed, 0.0) - model.energy(deformed, 7.0)
    assert work == pytest.approx(7.0 * model.load_pattern @ model.displacement(deformed), rel=1e-10)


def test_the_reference_is_an_equilibrium_at_zero_load(model):
    a, info = solve_equilibrium(model, np.zeros(model.n_dof), 0.0)
    assert info.converged and info.iterations == 0 and np.all(a == 0)
    # out-of-balance force at the reference, against the force 1 pN puts on the control net
    assert np.linalg.norm(model.residual(a, 0.0)) < 1e-9 * np.linalg.norm(model.reduced_load)


def test_reference_diameters_are_those_of_the_evans_fung_cell():
    surface, fit_error = rbc_octant(3, 16)
    model = ShellModel(surface, SET1)
    d = model.diameters(np.zeros(model.n_dof))
    half_thickness = -minimize_scalar(lambda r: -evans_fung_profile(r), bounds=(0, RBC_RADIUS),
                                      method="bounded", options={"xatol": 1e-10}).fun
    assert d.axial == pytest.approx(2 * RBC_RADIUS, abs=1e-12)
    assert d.transverse == pytest.approx(2 * RBC_RADIUS, abs=1e-12)
    assert abs(d.polar - 2 * half_thickness) <= 2 * fit_error + 1e-9


def test_bad_input_raises(surface, model):
    with pytest.raises(ValueError, match="load_pattern"):
        ShellModel(surface, SET1, load_pattern=np.zeros(5))
    with pytest.raises(ValueError, match="a must"):
        model.energy(np.zeros(3), 0.0)


def test_tweezers_load_path_stretches_the_cell():
    """16 equal steps to 200 pN, set 1, p = 3, 12 x 12: every step converges, the cell lengthens along the pull
    and narrows across it (Figure 6)."""
    model = tweezers_model(rbc_octant(3, 12)[0], SET1)
    loads = np.linspace(12.5, 200.0, 16)
    diameters = []
    follow_load_path(model, np.zeros(model.n_dof), loads,
                     lambda load, a, info: diameters.append(model.diameters(a)))
    axial = np.array([2 * RBC_RADIUS] + [d.axial for d in diameters])
    transverse = np.array([2 * RBC_RADIUS] + [d.transverse for d in diameters])
    assert len(diameters) == 16
    assert np.all(np.diff(axial) > 0) and np.all(np.diff(transverse) < 0)
    # hardening of the spectrin network: the axial stiffness grows along the path
    assert np.diff(axial)[-1] < 0.5 * np.diff(axial)[1]


def test_the_tangent_after_the_residual_at_its_point_equals_a_fresh_one(surface, deformed):
    """Newton asks for the tangent where the line search just took the residual: the tangent then reuses that
    residual (ShellModel._internal) and equals, bit for bit, the one of a model that never saw the point, as q_int
    does: a run's path must not depend on which call computed what."""
    seen, fresh = tweezers_model(surface, SET1), tweezers_model(surface, SET1)
    r = seen.residual(deformed, 40.0)
    K_seen, K_fresh = seen.tangent(deformed, 40.0), fresh.tangent(deformed, 40.0)
    assert np.array_equal(r, fresh.residual(deformed, 40.0))
    assert (K_seen.sparse != K_fresh.sparse).nnz == 0
    (c, v), = K_seen.rank_one
    (c_fresh, v_fresh), = K_fresh.rank_one
    assert c == c_fresh and np.array_equal(v, v_fresh)
