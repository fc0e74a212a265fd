"""RBC (eq. 52) and sphere octant patches: fit accuracy, area and volume (eq. 8) against independent 1D quadrature,
symmetry-plane edges, orientation, and the quadrature rule that integrates them."""
import numpy as np
import pytest

from shell_iga.geometry import (RBC_RADIUS, UNIFORM, enclosed_volume, evans_fung_meridian, evans_fung_profile,
                                exact_rbc_area_volume, rbc_octant, sphere_octant, surface_area)
from shell_iga.nurbs import graded_breaks
from shell_iga.quadrature import gauss_quadrature, sub_quadrature

RNG = np.random.default_rng(1)


def test_profile_and_meridian_agree():
    t = np.linspace(0.0, 0.5 * np.pi, 50)
    x, r = evans_fung_meridian(t)
    assert np.allclose(x, evans_fung_profile(r), atol=1e-14)
    assert evans_fung_profile(RBC_RADIUS) == 0.0


def test_exact_area_volume_of_a_sphere():
    # c0 = 2, c1 = c2 = 0 turns eq. 52 into a sphere of radius R
    A, V = exact_rbc_area_volume(R=2.5, c0=2.0, c1=0.0, c2=0.0)
    assert A == pytest.approx(4 * np.pi * 2.5 ** 2, rel=1e-12)
    assert V == pytest.approx(4 / 3 * np.pi * 2.5 ** 3, rel=1e-12)


def test_exact_rbc_values_match_a_dense_polyline_of_revolution():
    # Pappus on 2e5 meridian chords: second-order accurate, independent of the meridian's speed formula
    t = np.linspace(0.0, 0.5 * np.pi, 200001)
    x, r = evans_fung_meridian(t)
    chord = np.hypot(np.diff(x), np.diff(r))
    r_mid, x_mid = 0.5 * (r[1:] + r[:-1]), 0.5 * (x[1:] + x[:-1])
    area = 2 * np.sum(2 * np.pi * r_mid * chord)
    volume = 2 * np.sum(np.pi * (r[1:] ** 2 - r[:-1] ** 2) * x_mid)
    A, V = exact_rbc_area_volume()
    assert A == pytest.approx(area, rel=1e-8) and V == pytest.approx(volume, rel=1e-8)


def test_exact_rbc_values_are_those_of_a_human_cell():
    # A ~ 134 um^2 and V ~ 94 um^3 are the Evans-Fung cell's known size
    A, V = exact_rbc_area_volume()
    assert 130 < A < 140 and 90 < V < 98


@pytest.mark.parametrize("degree, ctrl", [(2, 3), (2, 9), (3, 6), (4, 11), (5, 12)])
def test_sphere_octant_area_and_volume_exact(degree, ctrl):
    radius = 1.7
    surface = sphere_octant(radius, degree, ctrl)
    assert surface.shape == (ctrl, ctrl) and surface.degree == (degree, degree)
    # the geometry is exact; the integrands are rational, so Gauss needs more than p + 1 points on coarse meshes
    assert surface_area(surface, 12) == pytest.approx(4 * np.pi * radius ** 2 / 8, rel=1e-10)
    assert enclosed_volume(surface, 12) == pytest.approx(np.pi * radius ** 3 / 6, rel=1e-10)
    u, v = RNG.random((2, 500))
    assert np.allclose(np.linalg.norm(surface.evaluate(u, v), axis=1), radius, atol=1e-13)


@pytest.mark.parametrize("degree, ctrl, grading", [(2, 9, ((8.0, 1), (32.0, 1))), (3, 14, ((16.0, 0), UNIFORM)),
                                                   (5, 12, ((4.0, 1), (64.0, 1)))])
def test_graded_sphere_octant_is_exact(degree, ctrl, grading):
    radius = 1.7
    surface = sphere_octant(radius, degree, ctrl, grading)
    for d in range(2):
        assert np.allclose(np.unique(surface.knots[d]), graded_breaks(ctrl - degree, *grading[d]), rtol=0, atol=1e-15)
    assert surface_area(surface, 12) == pytest.approx(4 * np.pi * radius ** 2 / 8, rel=1e-10)
    assert enclosed_volume(surface, 12) == pytest.approx(np.pi * radius ** 3 / 6, rel=1e-10)
    u, v = RNG.random((2, 500))
    assert np.allclose(np.linalg.norm(surface.evaluate(u, v), axis=1), radius, rtol=0, atol=1e-13)


@pytest.mark.parametrize("ratio, toward", [(32.0, 1), (8.0, 0)])
def test_grading_the_azimuth_leaves_the_rbc_surface_unchanged(ratio, toward):
    # the meridian fit depends on the u knots only; the v knots come from knot insertion into the exact circle
    uniform, fit_error = rbc_octant(3, 14)
    graded, graded_error = rbc_octant(3, 14, grading=(UNIFORM, (ratio, toward)))
    assert graded_error == fit_error
    u, v = RNG.random((2, 500))
    # round-off of a k-th derivative grows like 1 / h_min^k, h_min ~ 1e-2 the shortest v span
    for order, a, b in zip((0, 1, 1, 2, 2, 2), uniform.derivatives(u, v), graded.derivatives(u, v)):
        assert np.allclose(a, b, rtol=0, atol=1e-12 * np.abs(a).max() * 100 ** order)


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_fit_error_on_graded_knots_converges_near_the_optimal_rate(degree):
    # on knots graded toward the rim (a fixed smooth map of uniform knots) the best-approximation rate p + 1 is
    # approached from below: measured 3.9, 3.8, 4.4 for p = 2, 3, 4 between 16 and 32 control points
    ctrl = np.array([16, 32])
    errors = np.array([rbc_octant(degree, n, grading=((16.0, 1), (16.0, 1)))[1] for n in ctrl])
    rate = np.log(errors[0] / errors[1]) / np.log((ctrl[1] - degree) / (ctrl[0] - degree))
    assert rate > degree + 0.25


def test_fit_error_meets_goal_at_p3_24x24():
    _, fit_error = rbc_octant(3, 24)
    assert 0 < fit_error < 1e-3


@pytest.mark.parametrize("degree", [2, 3, 4])
def test_fit_error_converges_at_optimal_rate(degree):
    # best approximation of a smooth curve by degree-p splines: O(h^(p+1)) in the max norm
    ctrl = np.array([12, 24])
    errors = np.array([rbc_octant(degree, n)[1] for n in ctrl])
    rate = np.log(errors[0] / errors[1]) / np.log((ctrl[1] - degree) / (ctrl[0] - degree))
    assert rate > degree + 0.5


def test_rbc_area_and_volume_converge():
    A, V = exact_rbc_area_volume()
    errors = []
    for n in (8, 12, 16, 24):
        surface, _ = rbc_octant(3, n)
        errors.append([abs(8 * surface_area(surface) / A - 1), abs(8 * enclosed_volume(surface) / V - 1)])
    errors = np.array(errors)
    assert np.all(np.diff(errors, axis=0) < 0)
    assert np.all(errors[-1] < 1e-5)


def test_sphere_fitted_as_rbc_profile():
    # the same fitting path applied to a sphere (c0 = 2, c1 = c2 = 0) must approach the exact sphere
    surface, fit_error = rbc_octant(3, 16, R=2.0, coefficients=(2.0, 0.0, 0.0))
    assert fit_error < 1e-4
    u, v = RNG.random((2, 500))
    assert np.allclose(np.linalg.norm(surface.evaluate(u, v), axis=1), 2.0, atol=2 * fit_error)
    assert 8 * enclosed_volume(surface) == pytest.approx(4 / 3 * np.pi * 8, rel=1e-5)


@pytest.fixture(scope="module", params=["rbc", "sphere", "rbc graded", "sphere graded"])
def octant(request):
    grading = ((16.0, 1), (16.0, 1)) if "graded" in request.param else (UNIFORM, UNIFORM)
    if request.param.startswith("rbc"):
        return rbc_octant(3, 10, grading=grading)[0]
    return sphere_octant(RBC_RADIUS, 3, 10, grading)


def test_edges_lie_on_symmetry_planes(octant):
    s = np.linspace(0.0, 1.0, 101)
    zero, one = np.zeros_like(s), np.ones_like(s)
    assert np.allclose(octant.evaluate(one, s)[:, 0], 0.0, atol=1e-14)    # rim on x = 0
    assert np.allclose(octant.evaluate(s, zero)[:, 2], 0.0, atol=1e-14)   # v = 0 on z = 0
    assert np.allclose(octant.evaluate(s, one)[:, 1], 0.0, atol=1e-14)    # v = 1 on y = 0
    pole = octant.evaluate(zero, s)
    assert np.allclose(pole, pole[0], atol=1e-14) and np.allclose(pole[0, 1:], 0.0, atol=1e-14)
    assert pole[0, 0] > 0


def test_surface_meets_symmetry_planes_at_right_angles(octant):
    s = np.linspace(0.0, 1.0, 101)
    off_pole = s[1:]  # x_v vanishes on the collapsed pole row
    unit = lambda a: a / np.linalg.norm(a, axis=1, keepdims=True)
    assert np.allclose(np.abs(unit(octant.derivatives(np.ones_like(s), s)[1])[:, 0]), 1.0, atol=1e-12)
    assert np.allclose(np.abs(unit(octant.derivatives(off_pole, 0 * off_pole)[2])[:, 2]), 1.0, atol=1e-12)
    assert np.allclose(np.abs(unit(octant.derivatives(off_pole, 0 * off_pole + 1)[2])[:, 1]), 1.0, atol=1e-12)
    # tangent plane at the pole perpendicular to x
    assert np.allclose(octant.derivatives(np.zeros_like(s), s)[1][:, 0], 0.0, atol=1e-12)


def test_rbc_patch_is_a_surface_of_revolution_close_to_eq52():
    surface, fit_error = rbc_octant(3, 12)
    u = np.repeat(np.linspace(0, 1, 41), 41)
    v = np.tile(np.linspace(0, 1, 41), 41)
    x = surface.evaluate(u, v)
    rho = np.hypot(x[:, 1], x[:, 2]).reshape(41, 41)
    assert np.allclose(rho, rho[:, :1], atol=1e-13)
    # |x| <= f(rho) + fit error: every point is within the fit error of the exact meridian
    assert np.all(np.abs(np.abs(x[:, 0]) - evans_fung_profile(rho.ravel())) < 10 * fit_error + 1e-12)


def test_normal_points_outward(octant):
    q = gauss_quadrature(octant)
    P = octant.control_points.reshape(-1, 3)[q.ctrl]
    X = np.einsum("na,nak->nk", q.R, P)
    G = np.einsum("nac,nak->cnk", q.dR, P)
    normal = np.cross(G[0], G[1])
    # at the pole the outward normal is +x; at the rim it is radial in the y-z plane
    near_pole = q.uv[:, 0] < 0.05
    assert np.all(normal[near_pole, 0] > 0)
    near_rim = q.uv[:, 0] > 0.95
    assert np.all(np.einsum("nk,nk->n", normal[near_rim, 1:], X[near_rim, 1:]) > 0)


def test_quadrature_weights_give_the_area(octant):
    q = gauss_quadrature(octant)
    P = octant.control_points.reshape(-1, 3)[q.ctrl]
    G = np.einsum("nac,nak->cnk", q.dR, P)
    A = np.linalg.norm(np.cross(G[0], G[1]), axis=1)
    assert A.min() > 0  # Gauss points stay off the collapsed pole row
    assert q.weight.sum() == pytest.approx(1.0, rel=1e-14)
    assert q.weight @ A == pytest.approx(surface_area(octant), rel=1e-14)
    n_el = [len(np.unique(k)) - 1 for k in octant.knots]
    assert q.uv.shape == (n_el[0] * n_el[1] * 16, 2) and set(np.unique(q.element)) == set(range(n_el[0] * n_el[1]))
    assert np.all(np.sort(np.unique(q.ctrl)) == np.arange(octant.n_ctrl))


def test_sub_quadrature_of_a_spherical_cap():
    radius = 2.0
    surface = sphere_octant(radius, 3, 9)
    a = 0.37
    q = sub_quadrature(surface, (0.0, a), (0.0, 1.0), n_gauss=6)
    P = surface.control_points.reshape(-1, 3)[q.ctrl]
    G = np.einsum("nac,nak->cnk", q.dR, P)
    cap = q.weight @ np.linalg.norm(np.cross(G[0], G[1]), axis=1)
    cos_theta = surface.evaluate([a], [0.5])[0, 0] / radius
    assert cap == pytest.approx(2 * np.pi * radius ** 2 * (1 - cos_theta) / 4, rel=1e-10)
    assert np.all(q.uv[:, 0] < a)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="ctrl_per_dir"):
        rbc_octant(3, 3)
    with pytest.raises(ValueError, match="degree"):
        rbc_octant(1, 10)
    with pytest.raises(ValueError, match="radius"):
        sphere_octant(-1.0, 3, 6)
    with pytest.raises(ValueError, match="n_gauss"):
        gauss_quadrature(sphere_octant(1.0, 2, 3), 0)
    with pytest.raises(ValueError, match="u_range"):
        sub_quadrature(sphere_octant(1.0, 2, 3), (0.5, 0.2), (0, 1))
