"""The membrane law (eqs. 16-25): derivatives by finite differences, the WLC force law, the stress-free plaquette
constant, Cauchy-Born consistency with a discrete network, and the small-strain moduli against closed forms."""
import dataclasses

import numpy as np
import pytest

from shell_iga.constitutive import (K_BOLTZMANN, PARAMETER_SETS, area_penalty_energy,
                                    helfrich_energy_density, membrane_energy_density, plaquette_constant,
                                    plaquette_energy, small_strain_moduli, volume_penalty_energy,
                                    wlc_link_energy)

SETS = sorted(PARAMETER_SETS)
READINGS = (1.5, 3.0)


def with_reading(name, links_per_triangle):
    return dataclasses.replace(PARAMETER_SETS[name], links_per_triangle=links_per_triangle)


def marko_siggia(params):
    """Link tension f(L_0) and stiffness k = df/dL at L_0 of the WLC interpolation formula of Marko and Siggia."""
    x0, kT = params.x_0, params.k_B_T
    f = kT / params.p * (0.25 / (1 - x0) ** 2 - 0.25 + x0)
    k = kT / (params.p * params.L_max) * (0.5 / (1 - x0) ** 3 + 1.0)
    return f, k


def central(f, x, h):
    """Fourth-order central difference of f at x."""
    return (8 * (f(x + h) - f(x - h)) - (f(x + 2 * h) - f(x - 2 * h))) / (12 * h)


def test_table2_units():
    p = PARAMETER_SETS["set1"]
    assert p.L_max == pytest.approx(0.1661) and p.L_0 == pytest.approx(0.0755) and p.p == pytest.approx(0.0187)
    # 1 pN um = 1e-18 J
    assert p.k_B_T * 1e-18 == pytest.approx(1.380649e-23 * 296)
    assert p.k_c * 1e-18 == pytest.approx(48.9 * 1.380649e-23 * 296)
    assert p.k_g == pytest.approx(-4.0 / 3.0 * p.k_c)
    assert p.k_s * p.A_tp == pytest.approx(263.3 * K_BOLTZMANN * 296)
    assert p.k_v(94.0) * 94.0 == pytest.approx(1.34e8 * K_BOLTZMANN * 296)
    assert p.A_tp == pytest.approx(np.sqrt(3) / 4 * 0.0755 ** 2)


@pytest.mark.parametrize("name", SETS)
def test_wlc_force_is_marko_siggia(name):
    """dw_sl/dL = k_B T / p (1 / (4 (1 - x)^2) - 1/4 + x), L = lam L_0 (the WLC force law behind eq. 16)."""
    p = PARAMETER_SETS[name]
    lam = np.linspace(0.3, 0.99 / p.x_0, 50)
    x = lam * p.x_0
    _, dw, _ = wlc_link_energy(lam, p)
    assert np.allclose(dw / p.L_0, p.k_B_T / p.p * (0.25 / (1 - x) ** 2 - 0.25 + x), rtol=1e-12)
    assert wlc_link_energy(0.0, p)[0] == 0.0


@pytest.mark.parametrize("name", SETS)
def test_wlc_derivatives(name):
    p = PARAMETER_SETS[name]
    lam = np.linspace(0.2, 0.95 / p.x_0, 40)
    w, dw, d2w = wlc_link_energy(lam, p)
    h = 1e-4
    assert np.allclose(central(lambda t: wlc_link_energy(t, p)[0], lam, h), dw, rtol=1e-8)
    assert np.allclose(central(lambda t: wlc_link_energy(t, p)[1], lam, h), d2w, rtol=1e-8)


def test_wlc_outside_contour_length():
    p = PARAMETER_SETS["set1"]
    w, dw, d2w = wlc_link_energy(np.array([1.0, 1.0 / p.x_0, 1.2 / p.x_0]), p)
    assert np.isfinite(w[0]) and np.all(np.isinf(w[1:])) and np.all(np.isnan(dw[1:])) and np.all(np.isnan(d2w[1:]))
    near = wlc_link_energy(np.array([0.9, 0.99, 0.999]) / p.x_0, p)[0]
    assert np.all(np.diff(near) > 0) and near[-1] > 100 * near[0]


@pytest.mark.parametrize("energy", [plaquette_energy, area_penalty_energy])
def test_areal_energy_derivatives(energy):
    p = PARAMETER_SETS["set2"]
    Lam = np.linspace(0.5, 2.0, 20)
    _, dw, d2w = energy(Lam, p)
    assert np.allclose(central(lambda t: energy(t, p)[0], Lam, 1e-4), dw, rtol=1e-8, atol=1e-12)
    assert np.allclose(central(lambda t: energy(t, p)[1], Lam, 1e-4), d2w, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("name", SETS)
def test_plaquette_constant_is_fedosovs_for_shared_links(name):
    p = with_reading(name, 1.5)
    x0, q = p.x_0, p.q
    fedosov = (np.sqrt(3) * p.A_tp ** (q + 1) * p.k_B_T * (4 * x0 ** 2 - 9 * x0 + 6)
               / (4 * p.p * p.L_max * q * (1 - x0) ** 2))
    assert plaquette_constant(p) == pytest.approx(fedosov, rel=1e-13)
    assert plaquette_constant(with_reading(name, 3.0)) == pytest.approx(2 * fedosov, rel=1e-13)


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("links_per_triangle", READINGS)
def test_reference_is_stress_free(name, links_per_triangle):
    p = with_reading(name, links_per_triangle)
    _, n, c = membrane_energy_density(np.zeros((2, 2)), p)
    link_stress = p.link_weight * wlc_link_energy(1.0, p)[1] / p.A_tp  # one link's share, the scale of n
    assert np.abs(n).max() <= 1e-12 * link_stress
    assert np.all(np.linalg.eigvalsh(c.reshape(4, 4)[[0, 1, 3]][:, [0, 1, 3]]) > 0)


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("links_per_triangle", READINGS)
def test_eq18_as_printed_is_not_stress_free(name, links_per_triangle):
    """n = [link_weight 3/2 w_sl'(1) - q C_q / A_tp^q] / A_tp I at eps = 0 (eq. 21) with eq. 18's C_q."""
    p = with_reading(name, links_per_triangle)
    x0 = p.x_0
    C_18 = 3 / 16 * p.k_B_T * p.A_tp ** p.q * p.L_max / (p.p * p.q) * (6 - 9 * x0 + 4 * x0 ** 2) / (1 - x0) ** 2
    tension = p.link_weight * 1.5 * wlc_link_energy(1.0, p)[1]
    residual_stress = (tension - p.q * C_18 / p.A_tp ** p.q) / p.A_tp
    assert abs(residual_stress) > 0.5 * tension / p.A_tp
    assert plaquette_constant(p) == pytest.approx(tension * p.A_tp ** p.q / p.q, rel=1e-13)


def random_strain(rng, scale):
    a = scale * rng.standard_normal((2, 2))
    return 0.5 * (a + a.T)


@pytest.mark.parametrize("links_per_triangle", READINGS)
@pytest.mark.parametrize("angle", [0.0, 0.7])
def test_membrane_density_derivatives(links_per_triangle, angle):
    p = with_reading("set1", links_per_triangle)
    rng = np.random.default_rng(3)
    eps = random_strain(rng, 0.15)
    w, n, c = membrane_energy_density(eps, p, angle)
    h = 1e-5
    for i, j in ((0, 0), (0, 1), (1, 1)):
        d = np.zeros((2, 2))
        d[i, j] = d[j, i] = 1.0
        # a symmetric perturbation of eps_ij and eps_ji together sees n_ij + n_ji
        dw = central(lambda t: membrane_energy_density(eps + t * d, p, angle)[0], 0.0, h)
        dn = central(lambda t: membrane_energy_density(eps + t * d, p, angle)[1], 0.0, h)
        assert dw == pytest.approx(np.sum(n * d), rel=1e-8)
        assert np.allclose(dn, np.einsum("ijkl,kl->ij", c, d), rtol=1e-7, atol=1e-9 * np.abs(c).max())


def network_energy(F, params, angle=0.0):
    """Cauchy-Born energy per reference area of a triangle of the regular network deformed by F (2 x 2)."""
    w = 0.0
    for psi in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
        e = np.array([np.cos(angle + psi), np.sin(angle + psi)])
        w += params.link_weight * wlc_link_energy(np.linalg.norm(F @ e), params)[0]
    Lam = np.linalg.det(F)
    return (w + plaquette_energy(Lam, params)[0] + area_penalty_energy(Lam, params)[0]) / params.A_tp


@pytest.mark.parametrize("links_per_triangle", READINGS)
def test_membrane_density_is_cauchy_born(links_per_triangle):
    p = with_reading("set3", links_per_triangle)
    rng = np.random.default_rng(5)
    for _ in range(5):
        F = np.eye(2) + 0.2 * rng.standard_normal((2, 2))
        eps = 0.5 * (F.T @ F - np.eye(2))
        assert membrane_energy_density(eps, p, 0.4)[0] == pytest.approx(network_energy(F, p, 0.4), rel=1e-12)


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("links_per_triangle", READINGS)
def test_small_strain_moduli_closed_form(name, links_per_triangle):
    """mu = 3 lw (k L0^2 + 3 f L0) / (8 A_tp) (simple shear, links only: det F = 1) and
    K = k_s + 3 lw (k L0^2 + (2q + 1) f L0) / (4 A_tp) (isotropic stretch, links, plaquette and area terms)."""
    p = with_reading(name, links_per_triangle)
    f, k = marko_siggia(p)
    L0, lw = p.L_0, p.link_weight
    mu, K = small_strain_moduli(p)
    assert mu == pytest.approx(3 * lw * (k * L0 ** 2 + 3 * f * L0) / (8 * p.A_tp), rel=1e-10)
    assert K == pytest.approx(p.k_s + 3 * lw * (k * L0 ** 2 + (2 * p.q + 1) * f * L0) / (4 * p.A_tp), rel=1e-10)
    # the same shear modulus as the curvature of the discrete network's energy in simple shear
    shear = central(lambda g: central(lambda t: network_energy(np.array([[1.0, t], [0.0, 1.0]]), p), g, 1e-3),
                    0.0, 1e-3)
    assert shear == pytest.approx(mu, rel=1e-6)


@pytest.mark.parametrize("name", SETS)
def test_small_strain_law_is_isotropic(name):
    """Hexagonal symmetry: c_ijkl = lambda d_ij d_kl + mu (d_ik d_jl + d_il d_jk) whatever the network angle."""
    p = PARAMETER_SETS[name]
    _, _, c = membrane_energy_density(np.zeros((2, 2)), p)
    mu, K = small_strain_moduli(p)
    d = np.eye(2)
    iso = (K - mu) * np.einsum("ij,kl->ijkl", d, d) + mu * (np.einsum("ik,jl->ijkl", d, d)
                                                            + np.einsum("il,jk->ijkl", d, d))
    assert np.allclose(c, iso, rtol=0, atol=1e-12 * K)
    for angle in (0.3, 1.1, 2.0):
        assert np.allclose(small_strain_moduli(p, angle), (mu, K), rtol=1e-12)


def test_set1_shear_modulus_matches_literature():
    """About 6.3 uN/m (Fedosov et al. 2010; 4-10 uN/m from optical tweezers): only the shared-link reading fits."""
    shared, _ = small_strain_moduli(with_reading("set1", 1.5))
    literal, _ = small_strain_moduli(with_reading("set1", 3.0))
    assert 6.0 < shared < 7.0
    assert literal == pytest.approx(2 * shared, rel=1e-12)


def test_helfrich_and_volume_penalty():
    p = PARAMETER_SETS["set1"]
    w, w_J, w_K = helfrich_energy_density(0.3, -0.2, p)
    assert w == pytest.approx(0.5 * p.k_c * 0.09 - 0.2 * p.k_g)
    assert central(lambda J: helfrich_energy_density(J, -0.2, p)[0], 0.3, 1e-3) == pytest.approx(w_J)
    assert central(lambda K: helfrich_energy_density(0.3, K, p)[0], -0.2, 1e-3) == pytest.approx(w_K)
    W, pressure, dp = volume_penalty_energy(11.0, 10.0, 5.0)
    assert (W, pressure, dp) == pytest.approx((0.25, 0.5, 0.5))
    assert central(lambda v: volume_penalty_energy(v, 10.0, 5.0)[0], 11.0, 1e-3) == pytest.approx(pressure)


@pytest.mark.parametrize("changes, key", [({"L_0": 0.2}, "L_0"), ({"p": -1.0}, "p"),
                                          ({"links_per_triangle": 2.0}, "links_per_triangle")])
def test_bad_parameters(changes, key):
    with pytest.raises(ValueError, match=key):
        dataclasses.replace(PARAMETER_SETS["set1"], **changes)


def test_bad_arguments():
    p = PARAMETER_SETS["set1"]
    with pytest.raises(ValueError, match="V"):
        p.k_v(0.0)
    with pytest.raises(ValueError, match="eps"):
        membrane_energy_density(np.zeros(3), p)
