"""Kinematics (eqs. 1-8) and the pointwise integrands (eqs. 19-22, 8): finite-difference gradients and Hessians in
the local state, and exact values for homogeneous deformations of a plane and for an inflated sphere."""
import dataclasses

import numpy as np
import pytest
from scipy.integrate import quad as adaptive_quad

from shell_iga.constitutive import PARAMETER_SETS, helfrich_energy_density, membrane_energy_density
from shell_iga.energies import area_point, bending_point, link_stretch_ratio, membrane_point, volume_point
from shell_iga.geometry import rbc_octant, sphere_octant
from shell_iga.kinematics import (G1, G2, G11, G12, G22, X as X_SLOT, areal_stretch, curvature_change,
                                  current_state, enclosed_volume, green_lagrange, link_stretch, reference_geometry)
from shell_iga.nurbs import NurbsSurface
from shell_iga.quadrature import gauss_quadrature

SET1 = PARAMETER_SETS["set1"]
POINTS = {
    "membrane": lambda s, ref, p: membrane_point(s, ref, p),
    "area": lambda s, ref, p: area_point(s, ref, p),
    "bending": lambda s, ref, p: bending_point(s, ref, p),
    "volume": lambda s, ref, p: volume_point(s),
}


@pytest.fixture(scope="module")
def rbc():
    surface, _ = rbc_octant(3, 8)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1, 3)
    return quad, X, reference_geometry(quad, X)


def rotation(rng):
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def central(f, h):
    """Fourth-order central difference of t -> f(t) at t = 0."""
    return (8 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12 * h)


@pytest.mark.parametrize("term", sorted(POINTS))
def test_point_derivatives(rbc, term):
    """grad_s = d energy / ds and hess_s = d grad_s / ds along random directions, point by point."""
    quad, X, ref = rbc
    s = perturbed_state(quad, X, 11)
    assert link_stretch_ratio(s, ref, SET1).max() < 0.8
    d = np.abs(s).mean(axis=(0, 2))[None, :, None] * np.random.default_rng(1).standard_normal(s.shape)
    energy, grad, hess = POINTS[term](s, ref, SET1)
    fd_grad = central(lambda t: POINTS[term](s + t * d, ref, SET1)[0], 1e-4)
    fd_hess = central(lambda t: POINTS[term](s + t * d, ref, SET1)[1], 1e-4)
    exact_grad = np.einsum("qai,qai->q", grad, d)
    exact_hess = np.einsum("qaibj,qbj->qai", hess, d)
    assert np.abs(fd_grad - exact_grad).max() <= 1e-7 * np.abs(exact_grad).max()
    assert np.abs(fd_hess - exact_hess).max() <= 1e-7 * np.abs(exact_hess).max()
    assert np.allclose(hess, np.transpose(hess, (0, 3, 4, 1, 2)), rtol=0, atol=1e-13 * np.abs(hess).max())


def perturbed_state(quad, X, seed, amplitude=0.02):
    s0 = current_state(quad, X)
    scale = np.abs(s0).mean(axis=(0, 2))[None, :, None]
    return s0 + amplitude * scale * np.random.default_rng(seed).standard_normal(s0.shape)


@pytest.mark.parametrize("links_per_triangle", [1.5, 3.0])
def test_membrane_gradient_is_membrane_force(rbc, links_per_triangle):
    """Eqs. 20, 21, 28: the integrand is w_m(eps) A and d/dg_a of it is A n^ab g_b, with eps and n carried between
    the contravariant basis and the orthonormal link frame (E1, E2) by E_i . G^a."""
    quad, X, ref = rbc
    params = dataclasses.replace(SET1, links_per_triangle=links_per_triangle)
    s = perturbed_state(quad, X, 12)
    E = np.stack([ref.links[:, 0], np.cross(ref.G3, ref.links[:, 0])], axis=1)  # (n_q, i, 3)
    T = np.einsum("qik,qak->qia", E, ref.G_contra)  # E_i . G^a
    eps = np.einsum("qia,qab,qjb->qij", T, green_lagrange(s, ref), T)
    w_m, n, _ = membrane_energy_density(eps, params)
    n_contra = np.einsum("qia,qij,qjb->qab", T, n, T)
    energy = membrane_point(s, ref, params)[0] + area_point(s, ref, params)[0]
    grad = membrane_point(s, ref, params)[1] + area_point(s, ref, params)[1]
    assert np.allclose(energy, w_m * ref.A, rtol=1e-12)
    expected = ref.A[:, None, None] * np.einsum("qab,qbk->qak", n_contra, s[:, G1:G2 + 1])
    assert np.allclose(grad[:, G1:G2 + 1], expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    assert np.all(grad[:, [X_SLOT, G11, G12, G22]] == 0.0)


def test_bending_gradient_is_bending_moment(rbc):
    """Eqs. 22, 23, 28: d/dg_ab of w_b a is -a m^ab g3 (d chi_ab = -d g_ab . g3), with
    m^ab = k_c J G^ab + k_g cof(chi)_ab / det G_ab; the symmetric pair g_12 = g_21 collects m^12 + m^21."""
    quad, X, ref = rbc
    s = perturbed_state(quad, X, 13)
    chi = curvature_change(s, ref)
    J = np.einsum("qab,qab->q", ref.metric_inv, chi)
    cofactor = np.stack([np.stack([chi[:, 1, 1], -chi[:, 0, 1]], -1), np.stack([-chi[:, 1, 0], chi[:, 0, 0]], -1)], 1)
    m = SET1.k_c * J[:, None, None] * ref.metric_inv + SET1.k_g * cofactor / np.linalg.det(ref.metric)[:, None, None]
    normal = np.cross(s[:, G1], s[:, G2])  # a g3
    grad = bending_point(s, ref, SET1)[1]
    for slot, (a, b), multiplicity in ((G11, (0, 0), 1), (G12, (0, 1), 2), (G22, (1, 1), 1)):
        expected = -multiplicity * m[:, a, b, None] * normal
        assert np.allclose(grad[:, slot], expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    assert np.all(grad[:, X_SLOT] == 0.0)


def plane_patch(a, b, frame):
    """The parallelogram X(u, v) = u a + v b in the plane spanned by frame[:, :2], as a degree-(2, 2) NURBS."""
    t = np.array([0.0, 0.5, 1.0])
    local = t[:, None, None] * a + t[None, :, None] * b
    points = np.einsum("ij,uvj->uvi", frame[:, :2], local)
    knots = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    return NurbsSurface((2, 2), (knots, knots), points, np.ones((3, 3)))


@pytest.mark.parametrize("links_per_triangle", [1.5, 3.0])
def test_homogeneous_plane_deformation(links_per_triangle):
    """x = F X on a skewed parallelogram: eps in the frame E1 = G_1/|G_1|, E2 = G3 x E1 is (F^T F - I)/2 there, and
    the integrands are w_m(eps) A, w_s A / A_tp with Lambda = det, and zero bending."""
    params = dataclasses.replace(PARAMETER_SETS["set2"], links_per_triangle=links_per_triangle)
    rng = np.random.default_rng(2)
    frame = rotation(rng)
    a, b = np.array([2.0, 0.3]), np.array([0.7, 1.5])
    surface = plane_patch(a, b, frame)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1, 3)
    ref = reference_geometry(quad, X)
    F = np.eye(3) + 0.15 * rng.standard_normal((3, 3))
    s = current_state(quad, X @ F.T)
    E1 = frame[:, :2] @ a / np.linalg.norm(a)
    E2 = np.cross(frame[:, 2], E1)
    FE = F @ np.stack([E1, E2], axis=1)
    eps = 0.5 * (FE.T @ FE - np.eye(2))
    area = abs(np.cross(a, b))
    w_m = membrane_energy_density(eps, params)[0]
    Lam = np.linalg.norm(np.cross(FE[:, 0], FE[:, 1]))
    w_s = 0.5 * params.k_s * (Lam - 1.0) ** 2
    assert quad.weight @ (membrane_point(s, ref, params)[0] + area_point(s, ref, params)[0]) \
        == pytest.approx(w_m * area, rel=1e-12)
    assert quad.weight @ area_point(s, ref, params)[0] == pytest.approx(w_s * area, rel=1e-12)
    assert np.abs(bending_point(s, ref, params)[0]).max() < 1e-12 * params.k_c
    assert np.allclose(areal_stretch(s, ref), Lam, rtol=1e-13)
    # the stretch of each link direction is |F e|
    lam = np.linalg.norm(np.einsum("ij,qlj->qli", F, ref.links), axis=2)
    assert np.allclose(link_stretch(s, ref), lam, rtol=1e-13)
    assert np.allclose(link_stretch_ratio(s, ref, params), lam.max(axis=1) * params.x_0, rtol=1e-13)


@pytest.mark.parametrize("stretch", [0.8, 1.0, 1.3])
def test_inflated_sphere(stretch):
    """x = c X of a sphere of radius R: eps_ab = (c^2 - 1) G_ab / 2, chi_ab = (c R - R) G_ab / R^2, so
    J = 2 (c - 1) / R, K = (c - 1)^2 / R^2, Lambda = c^2, lam = c, v = c^3 pi R^3 / 6."""
    R = 2.5
    surface = sphere_octant(R, 3, 12)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1, 3)
    ref = reference_geometry(quad, X)
    s = current_state(quad, stretch * X)
    assert np.allclose(green_lagrange(s, ref), 0.5 * (stretch ** 2 - 1) * ref.metric, rtol=0, atol=1e-13)
    assert np.allclose(curvature_change(s, ref), (stretch - 1) / R * ref.metric, rtol=0, atol=1e-12)
    assert np.allclose(areal_stretch(s, ref), stretch ** 2, rtol=1e-13)
    assert np.allclose(link_stretch(s, ref), stretch, rtol=1e-13)
    w_b, _, _ = helfrich_energy_density(2 * (stretch - 1) / R, (stretch - 1) ** 2 / R ** 2, SET1)
    a = stretch ** 2 * ref.A
    # rtol: near the pole G^22 ~ 1/|G_2|^2 amplifies round-off in chi_22
    assert np.allclose(bending_point(s, ref, SET1)[0], w_b * a, rtol=1e-8, atol=1e-14 * SET1.k_c * a.max())
    w_m = membrane_energy_density(0.5 * (stretch ** 2 - 1) * np.eye(2), SET1)[0]
    assert np.allclose(membrane_point(s, ref, SET1)[0] + area_point(s, ref, SET1)[0], w_m * ref.A, rtol=1e-12)
    assert enclosed_volume(s, quad.weight) == pytest.approx(stretch ** 3 * np.pi * R ** 3 / 6, rel=1e-12)
    assert quad.weight @ volume_point(s)[0] == pytest.approx(enclosed_volume(s, quad.weight), rel=1e-14)


@pytest.mark.parametrize("links_per_triangle", [1.5, 3.0])
def test_spheroid_energies(links_per_triangle):
    """x = (c X_1, X_2, X_3) maps the sphere of radius R (pole on x) onto a spheroid, exactly on the control net.

    At polar angle t the meridian stretches by lam = sqrt(c^2 sin^2 t + cos^2 t) and the parallel not at all, so
    eps = diag((lam^2 - 1) / 2, 0) in the link frame (E1 along the meridian); both principal curvatures give
    chi^a_b = (c / lam - 1) / R delta^a_b. The energies are then 1D integrals over t, done adaptively.
    """
    params = dataclasses.replace(SET1, links_per_triangle=links_per_triangle)
    R, c = 2.0, 1.3
    surface = sphere_octant(R, 3, 16)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1, 3)
    ref = reference_geometry(quad, X)
    s = current_state(quad, X * np.array([c, 1.0, 1.0]))

    def lam(t):
        return np.sqrt(c ** 2 * np.sin(t) ** 2 + np.cos(t) ** 2)

    def membrane(t):
        return membrane_energy_density(np.diag([0.5 * (lam(t) ** 2 - 1), 0.0]), params)[0]

    def bending(t):
        k = (c / lam(t) - 1) / R
        return helfrich_energy_density(2 * k, k ** 2, params)[0] * lam(t)

    def octant_integral(f):
        return adaptive_quad(lambda t: f(t) * R ** 2 * np.sin(t), 0, np.pi / 2, epsabs=0, epsrel=1e-13)[0] * np.pi / 2

    W_m = quad.weight @ (membrane_point(s, ref, params)[0] + area_point(s, ref, params)[0])
    assert W_m == pytest.approx(octant_integral(membrane), rel=1e-10)
    assert quad.weight @ bending_point(s, ref, params)[0] == pytest.approx(octant_integral(bending), rel=1e-10)
    assert enclosed_volume(s, quad.weight) == pytest.approx(c * np.pi * R ** 3 / 6, rel=1e-12)


def test_rigid_motion_leaves_strain_and_curvature(rbc):
    quad, X, ref = rbc
    rng = np.random.default_rng(4)
    s = current_state(quad, X @ rotation(rng).T + rng.standard_normal(3))
    assert np.abs(green_lagrange(s, ref)).max() < 1e-13 * np.abs(ref.metric).max()
    assert np.abs(curvature_change(s, ref)).max() < 1e-11 * np.abs(ref.B).max()
    assert np.allclose(link_stretch(s, ref), 1.0, rtol=1e-13)


def test_reference_link_frame(rbc):
    """The three link directions are unit tangent vectors 120 degrees apart, the first along G_1."""
    _, _, ref = rbc
    e = ref.links
    assert np.allclose(np.linalg.norm(e, axis=2), 1.0)
    assert np.allclose(np.einsum("qlk,qk->ql", e, ref.G3), 0.0, atol=1e-14)
    assert np.allclose(np.einsum("qk,qk->q", e[:, 0], e[:, 1]), -0.5)
    assert np.allclose(np.einsum("qk,qk->q", e[:, 0], ref.G[:, 0]), np.linalg.norm(ref.G[:, 0], axis=1))
    assert np.allclose(np.einsum("qla,qak->qlk", ref.link_contra, ref.G), e)
    assert np.all(np.einsum("qk,qk->q", np.cross(ref.G[:, 0], ref.G[:, 1]), ref.X) > 0)  # outward normal


def test_current_state_rejects_wrong_size(rbc):
    quad, X, _ = rbc
    with pytest.raises(ValueError, match="x_ctrl"):
        current_state(quad, X[:-1])


def test_membrane_tension_is_zero_at_rest_and_the_area_modulus_times_the_area_strain():
    """Under an isotropic stretch lambda the mean tension is K (Lambda - 1) + O(Lambda - 1)^2, K the small-strain
    area modulus of the linearised law (network plus local area penalty), and 0 in the stress-free reference."""
    from shell_iga.constitutive import PARAMETER_SETS, small_strain_moduli
    from shell_iga.energies import membrane_tension
    from shell_iga.geometry import sphere_octant
    from shell_iga.kinematics import current_state, reference_geometry
    from shell_iga.quadrature import gauss_quadrature

    params = PARAMETER_SETS["set1"]
    surface = sphere_octant(3.91, 3, 8)
    quad = gauss_quadrature(surface)
    X = surface.control_points.reshape(-1, 3)
    ref = reference_geometry(quad, X)
    _, K = small_strain_moduli(params)
    assert np.abs(membrane_tension(current_state(quad, X), ref, params)).max() < 1e-12 * K
    gaps = []
    for d in (1e-3, 1e-4):
        tension = membrane_tension(current_state(quad, X * (1 + d)), ref, params)
        assert np.ptp(tension) < 1e-9 * tension.mean()  # uniform on the sphere
        gaps.append(abs(tension.mean() / ((1 + d) ** 2 - 1) - K))
    assert gaps[1] < 0.2 * gaps[0] and gaps[1] < 1e-3 * K
