"""External loads (eq. 34): exact totals, exact sphere integrals and convergence of the bead contact quadrature."""
import numpy as np
import pytest

from shell_iga.geometry import rbc_octant, sphere_octant
from shell_iga.loads import traction_loads, tweezers_contact, tweezers_loads
from shell_iga.quadrature import gauss_quadrature

RADIUS, D = 3.0, 1.1


def cap_angle():
    return np.arcsin(0.5 * D / RADIUS)


def quarter_cap_area():
    """Sphere surface inside the cylinder x^2 + y^2 <= (D/2)^2 about z, z > 0, in the octant: a quarter cap."""
    return 0.5 * np.pi * RADIUS**2 * (1 - np.cos(cap_angle()))


def quarter_cap_mean_x():
    """Mean of x over the quarter cap: R^3 int sin^2 t dt int cos phi dphi / area."""
    t = cap_angle()
    return RADIUS**3 * (t / 2 - np.sin(2 * t) / 4) / quarter_cap_area()


@pytest.fixture(scope="module")
def sphere():
    return sphere_octant(RADIUS, 3, 10)


@pytest.mark.parametrize("degree, n", [(2, 8), (3, 12)])
def test_tweezers_total_is_a_quarter_of_the_bead_force(degree, n):
    surface = rbc_octant(degree, n)[0]
    q = tweezers_loads(surface, 200.0).reshape(-1, 3)
    assert q[:, 2].sum() == pytest.approx(50.0, rel=1e-14)
    assert np.all(q[:, :2] == 0) and np.all(q[:, 2] >= 0)
    loaded = np.flatnonzero(q[:, 2])
    rows, cols = np.divmod(loaded, surface.shape[1])
    # only control points whose basis functions reach the corner u = v = 1 of the tip
    assert rows.min() >= surface.shape[0] - degree - 3 and cols.min() >= surface.shape[1] - degree - 3


def test_tweezers_load_is_linear_in_the_force(sphere):
    contact = tweezers_contact(sphere, D)
    assert np.allclose(tweezers_loads(sphere, 3.0, contact=contact), 3.0 * tweezers_loads(sphere, 1.0, contact=contact),
                       rtol=1e-14, atol=1e-15)


def test_contact_area_on_a_sphere_converges_to_the_quarter_cap_at_second_order(sphere):
    resolutions = np.array([0.1, 0.05, 0.025, 0.0125])
    errors = np.array([abs(tweezers_contact(sphere, D, r).area - quarter_cap_area()) for r in resolutions])
    rate = np.polyfit(np.log(resolutions), np.log(errors), 1)[0]
    assert abs(rate - 2) < 0.15
    assert errors[-1] < 5e-6 * quarter_cap_area()


def test_tweezers_virtual_work_of_a_linear_field_is_the_contact_mean(sphere):
    # NURBS reproduce the geometry map, so delta u_z = X_x at the control points is delta u_z = x on the surface:
    # q . delta u = (F/4) mean_c(x).
    q = tweezers_loads(sphere, 4.0).reshape(-1, 3)
    X = sphere.control_points.reshape(-1, 3)
    assert q[:, 2] @ X[:, 0] == pytest.approx(quarter_cap_mean_x(), rel=2e-6)
    assert q[:, 2] @ X[:, 1] == pytest.approx(quarter_cap_mean_x(), rel=2e-6)  # the cap is symmetric in x and y


def test_tweezers_distribution_converges(sphere):
    q = [tweezers_loads(sphere, 1.0, resolution_um=r) for r in (0.02, 0.005, 0.00125)]
    assert np.linalg.norm(q[2] - q[1]) < 0.25 * np.linalg.norm(q[1] - q[0])


def test_rbc_contact_area_exceeds_the_flat_quarter_disc():
    # the tip is convex, so its surface inside the cylinder is larger than the cylinder's cross-section
    area = tweezers_contact(rbc_octant(3, 24)[0], D).area
    assert np.pi * D**2 / 16 < area < 1.1 * np.pi * D**2 / 16


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_uniform_traction_on_a_sphere_octant(sphere, scale):
    quad = gauss_quadrature(sphere)
    x_ctrl = scale * sphere.control_points.reshape(-1, 3)
    f = np.tile([1.0, -2.0, 0.5], (len(quad.weight), 1))
    q = traction_loads(quad, x_ctrl, f).reshape(-1, 3)
    exact = np.array([1.0, -2.0, 0.5]) * 0.5 * np.pi * (scale * RADIUS) ** 2
    assert np.allclose(q.sum(axis=0), exact, rtol=1e-6)


def test_uniform_pressure_force_equals_the_projected_areas(sphere):
    # int p n dGamma over the octant = p pi R^2 / 4 along each axis (the symmetric projections on the three planes)
    quad = gauss_quadrature(sphere)
    X = np.einsum("qa,qak->qk", quad.R, sphere.control_points.reshape(-1, 3)[quad.ctrl])
    f = 2.0 * X / RADIUS
    total = traction_loads(quad, sphere.control_points, f).reshape(-1, 3).sum(axis=0)
    assert np.allclose(total, 2.0 * np.pi * RADIUS**2 / 4, rtol=1e-6)


def test_traction_total_equals_its_quadrature_exactly(sphere):
    quad = gauss_quadrature(sphere)
    rng = np.random.default_rng(0)
    x_ctrl = sphere.control_points.reshape(-1, 3) + 0.05 * rng.normal(size=(sphere.n_ctrl, 3))
    f = rng.normal(size=(len(quad.weight), 3))
    g = np.einsum("qac,qak->cqk", quad.dR, x_ctrl[quad.ctrl])
    a = np.linalg.norm(np.cross(g[0], g[1]), axis=1)
    q = traction_loads(quad, x_ctrl, f).reshape(-1, 3)
    assert np.allclose(q.sum(axis=0), (f * (a * quad.weight)[:, None]).sum(axis=0), rtol=1e-13, atol=1e-12)


def test_bad_input_raises(sphere):
    quad = gauss_quadrature(sphere)
    with pytest.raises(ValueError, match="f_q"):
        traction_loads(quad, sphere.control_points, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="contact_diameter_um"):
        tweezers_contact(sphere, -1.0)
    with pytest.raises(ValueError, match="force_pN"):
        tweezers_loads(sphere, np.nan)
