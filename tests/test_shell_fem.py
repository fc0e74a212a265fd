"""The rotation-free triangle shell (shell_fem): derivatives by finite differences per energy term, the stress-free
rest state, the exact inflated sphere at the discretisation's rate, rigid-motion invariance, the octant as an eighth
of the whole cell (the mirrored ghosts), the triangulation's volume (eq. 8) and the tweezers load."""
import numpy as np
import pytest

from shell_fem.mesh import octant_mesh, whole_cell_mesh
from shell_fem.model import FemShellModel, PressureProblem, octant_model, triangulation_volume, tweezers_loads
from shell_iga.constitutive import PARAMETER_SETS, membrane_energy_density
from shell_iga.geometry import exact_rbc_area_volume
from shell_iga.newton import NewtonOptions, follow_load_path

PARAMS = PARAMETER_SETS["set1"]
TERMS = ("membrane", "area", "bending", "volume")


def _perturbation(model, seed, size=0.02):
    """A smooth-ish random displacement of the reduced dofs, small enough to keep every link in its domain."""
    return size * np.random.default_rng(seed).standard_normal(model.n_dof)


@pytest.fixture(scope="module", params=TERMS)
def term_model(request):
    return octant_model(6, "rbc", 3.91, PARAMS, terms=(request.param,))


def _central_difference(f, a, seed, h=1e-6):
    """(f(a + h d) - f(a - h d)) / 2h along a random direction d, and d."""
    d = np.random.default_rng(seed).standard_normal(a.size)
    return (f(a + h * d) - f(a - h * d)) / (2 * h), d


def test_residual_is_minus_the_energy_gradient_per_term(term_model):
    a = _perturbation(term_model, 1)
    fd, d = _central_difference(lambda b: term_model.energy(b, 0.0), a, 2)
    slope = term_model.residual(a, 0.0) @ d
    assert abs(fd + slope) <= 1e-6 * abs(slope)


def test_tangent_is_the_residual_derivative_per_term(term_model):
    a = _perturbation(term_model, 3)
    K = term_model.tangent(a, 0.0)
    fd, d = _central_difference(lambda b: term_model.residual(b, 0.0), a, 4)
    Kd = K.matvec(d)
    assert np.linalg.norm(fd + Kd) <= 1e-6 * np.linalg.norm(Kd)
    assert abs(d @ K.matvec(d[::-1]) - d[::-1] @ K.matvec(d)) <= 1e-10 * np.linalg.norm(Kd) * np.linalg.norm(d)


@pytest.mark.parametrize("shape", ["rbc", "sphere"])
def test_the_reference_is_stress_free(shape):
    model = octant_model(12, shape, 3.91, PARAMS)
    # the force scale: the internal forces of a 0.1 % uniform dilation
    dilation = model.T_t @ (1e-3 * model.X) / np.asarray(model.T_t.multiply(model.T_t).sum(axis=1)).ravel()
    scale = np.linalg.norm(model.residual(dilation, 0.0))
    assert np.linalg.norm(model.residual(np.zeros(model.n_dof), 0.0)) <= 1e-10 * scale
    assert model.shell.energies(model.X)["bending"] == pytest.approx(0.0, abs=1e-20)


def _inflated_sphere(n, pressure, radius):
    model = octant_model(n, "sphere", radius, PARAMS, terms=("membrane", "area"))
    (_, a, _), = follow_load_path(PressureProblem(model, pressure), np.zeros(model.n_dof), [1.0],
                                  options=NewtonOptions(residual_rtol=1e-10, increment_rtol=1e-10))
    return np.linalg.norm(model.current_nodes(a), axis=1)


def test_inflated_sphere_converges_to_the_exact_membrane_answer_at_second_order():
    # equibiaxial stretch lam: W = 4 pi R^2 w(lam) - p 4/3 pi R^3 lam^3 stationary gives p = w'(lam) / (R lam^2),
    # w' = lam tr n (eq. 21) with eps = (lam^2 - 1) / 2 I
    radius, lam = 2.0, 1.1
    n_eps = membrane_energy_density(0.5 * (lam ** 2 - 1.0) * np.eye(2), PARAMS)[1]
    pressure = np.trace(n_eps) / (radius * lam)
    errors = [np.abs(_inflated_sphere(n, pressure, radius) - lam * radius).max() / ((lam - 1.0) * radius)
              for n in (8, 16, 32)]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # measured: errors 0.082, 0.024, 0.0070 of the exact displacement; rates 1.75, 1.81 (-> 2, linear triangles)
    assert errors[-1] < 0.01
    assert np.all(rates > 1.7)


def _rotation(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_energy_of_the_whole_cell_is_invariant_under_rigid_motions():
    mesh = whole_cell_mesh(octant_mesh(4))
    model = FemShellModel(mesh, "rbc", 3.91, PARAMS)
    a = _perturbation(model, 5)
    x = model.current_nodes(a)
    Q, c = _rotation(6), np.array([0.3, -1.2, 2.0])
    moved = ((x @ Q.T + c) - mesh.X).ravel()
    assert model.energy(moved, 0.0) == pytest.approx(model.energy(a, 0.0), rel=1e-12)
    f = model.residual(a, 0.0).reshape(-1, 3)
    scale = np.abs(f).sum()
    assert np.linalg.norm(f.sum(axis=0)) <= 1e-12 * scale
    assert np.linalg.norm(np.cross(x, f).sum(axis=0)) <= 1e-12 * scale * np.abs(x).max()
    # the internal forces turn with the cell
    assert np.allclose(model.residual(moved, 0.0).reshape(-1, 3), f @ Q.T, atol=1e-12 * scale)


def test_octant_with_mirrored_ghosts_is_an_eighth_of_the_whole_cell():
    octant = octant_model(5, "rbc", 3.91, PARAMS)
    whole_mesh = whole_cell_mesh(octant.mesh)
    whole = FemShellModel(whole_mesh, "rbc", 3.91, PARAMS)
    a = _perturbation(octant, 7)
    x = octant.current_nodes(a)
    # the symmetric state of the whole cell: each node the mirror image of its octant node
    index = {tuple(label): i for i, label in enumerate(octant.mesh.lattice)}
    source = np.array([index[tuple(np.abs(label))] for label in whole_mesh.lattice])
    x_whole = x[source] * np.where(whole_mesh.lattice < 0, -1.0, 1.0)
    e_octant = octant.shell.energies(octant.X + octant.displacement(a))
    e_whole = whole.shell.energies(x_whole.ravel())
    for term in ("membrane", "area", "bending"):
        assert 8 * e_octant[term] == pytest.approx(e_whole[term], rel=1e-12)
    assert 8 * octant.shell.volume(octant.X + octant.displacement(a)) == pytest.approx(
        whole.shell.volume(x_whole.ravel()), rel=1e-12)


def test_volume_is_that_of_the_polyhedron_and_converges_to_the_cell():
    exact = exact_rbc_area_volume()[1]
    errors = []
    for n in (8, 16, 32):
        model = octant_model(n, "rbc", 3.91, PARAMS)
        v = triangulation_volume(model.mesh.X, model.mesh.triangles)[0]
        assert model.shell.reference_volume == pytest.approx(v, rel=1e-13)
        errors.append(abs(8 * v - exact) / exact)
    # inscribed polyhedron: h^2
    assert np.all(np.log2(np.array(errors[:-1]) / np.array(errors[1:])) > 1.8)


def test_tweezers_load_carries_a_quarter_of_the_force_on_the_contact():
    mesh = octant_mesh(24)
    q = tweezers_loads(mesh, 200.0, 1.1).reshape(-1, 3)
    assert q[:, 2].sum() == pytest.approx(50.0, rel=1e-13)
    assert np.all(q[:, :2] == 0) and np.all(q[:, 2] >= 0)
    loaded = mesh.X[q[:, 2] > 0]
    edge = np.linalg.norm(mesh.X[mesh.triangles[:, 0]] - mesh.X[mesh.triangles[:, 1]], axis=1).max()
    assert np.all(np.hypot(loaded[:, 0], loaded[:, 1]) <= 0.55 + edge)
    assert np.all(loaded[:, 2] > 0.5 * mesh.X[:, 2].max())


def test_bad_input_raises():
    with pytest.raises(ValueError, match="n must be"):
        octant_mesh(1)
    with pytest.raises(ValueError, match="shape"):
        octant_mesh(4, "cube")
    with pytest.raises(ValueError, match="contact_diameter_um"):
        tweezers_loads(octant_mesh(4), 1.0, 0.0)


def test_tip_grading_keeps_the_planes_and_shrinks_the_tip_triangles_by_its_ratio():
    uniform, graded = octant_mesh(128), octant_mesh(128, tip_grading=4.0)
    assert np.all(graded.X[graded.lattice == 0] == 0.0)

    def tip_edge(mesh):
        tip = np.argmax(mesh.X[:, 2])
        around = mesh.triangles[(mesh.triangles == tip).any(axis=1)]
        return np.linalg.norm(mesh.X[around] - mesh.X[around][:, [1, 2, 0]], axis=2).mean()

    # G'(0) = 1 / ratio: the tip's triangles 4 times smaller, to O(h) (3.77 at n = 32, 3.94 at 128)
    assert tip_edge(uniform) / tip_edge(graded) == pytest.approx(4.0, rel=0.03)
    small = octant_mesh(12, tip_grading=4.0)
    whole_cell_mesh(small)  # still closes when mirrored
    model = FemShellModel(small, "rbc", 3.91, PARAMS)
    assert np.linalg.norm(model.residual(np.zeros(model.n_dof), 0.0)) < 1e-9
    with pytest.raises(ValueError, match="ratio"):
        octant_mesh(4, tip_grading=0.5)
