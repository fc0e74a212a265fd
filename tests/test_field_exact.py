"""Units, the exact single-shell sphere (eq. 36) and the Maxwell traction (eqs. 45-51), checked without a mesh:
finite differences against the interface and field equations, the time average behind eq. (47), known limits."""

import numpy as np
import pytest

from field_fem import maxwell, units
from field_fem.potential import ElectricalParameters
from field_fem.sphere import SingleShellSphere, table3_sphere

RNG = np.random.default_rng(7)


def unit_vectors(n):
    v = RNG.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def radial_derivative(phi, x, step=1e-5):
    """d phi / dr at x by a central difference along x / |x|."""
    n = x / np.linalg.norm(x, axis=1)[:, None]
    return (phi(x + step * n) - phi(x - step * n)) / (2 * step)


def gradient(phi, x, step=1e-5):
    return np.stack([(phi(x + step * e) - phi(x - step * e)) / (2 * step) for e in np.eye(3)], axis=1)


def laplacian(phi, x, step=1e-3):
    return sum(phi(x + step * e) - 2 * phi(x) + phi(x - step * e) for e in np.eye(3)) / step ** 2


# --- units ------------------------------------------------------------------------------------------------------

def test_complex_conductivity_and_admittance_in_micrometre_units():
    omega = 2 * np.pi * 5e5
    sigma = units.complex_conductivity(0.05, 80.0, 5e5)
    assert sigma == pytest.approx((0.05 + 1j * omega * 80.0 * 8.8541878128e-12) * 1e-6, rel=1e-14)
    assert units.admittance(2.0, 10e-3, 5e5) == pytest.approx((2.0 + 1j * omega * 10e-3) * 1e-12, rel=1e-14)
    # Y / sigma* is an inverse length: 1/m in SI is 1e-6 / um
    ratio_si = (1j * omega * 10e-3) / (0.05 + 1j * omega * 80.0 * 8.8541878128e-12)
    assert units.admittance(0.0, 10e-3, 5e5) / sigma == pytest.approx(ratio_si * 1e-6, rel=1e-14)


def test_maxwell_stress_unit_is_pascal():
    # 1 V across 1 um in vacuum: eps0 E^2 / 2 = 8.854e-12 * 1e12 / 2 N/m^2, and 1 N/m^2 = 1 pN/um^2
    E = np.array([[0.0, 0.0, 1.0]])  # V/um
    tau = maxwell.maxwell_stress(E, units.permittivity(1.0))
    assert tau[0, 2, 2] == pytest.approx(8.8541878128e-12 * 1e12 / 4, rel=1e-12)  # time average halves it


@pytest.mark.parametrize("call", [lambda: units.complex_conductivity(-1.0, 80.0, 5e5),
                                  lambda: units.admittance(0.0, -1.0, 5e5),
                                  lambda: units.angular_frequency(-5.0)])
def test_units_reject_negative_input(call):
    with pytest.raises(ValueError):
        call()


@pytest.mark.parametrize("key, value", [("sigma_in", -0.5), ("frequency", np.nan), ("voltage", np.inf)])
def test_parameters_reject_bad_values_naming_the_key(key, value):
    data = dict(sigma_in=0.5, eps_in=60.0, sigma_out=0.05, eps_out=80.0, membrane_capacitance=10e-3, frequency=5e5)
    data[key] = value
    with pytest.raises(ValueError, match=key):
        ElectricalParameters(**data)


def test_parameters_reject_a_membrane_without_admittance():
    with pytest.raises(ValueError, match="membrane admittance"):
        ElectricalParameters(0.5, 60.0, 0.05, 80.0, membrane_capacitance=10e-3, frequency=0.0)


# --- exact sphere -----------------------------------------------------------------------------------------------

def test_sphere_satisfies_the_interface_conditions_36():
    s = table3_sphere()
    x = s.radius * unit_vectors(50)
    flux_in = s.sigma_in * radial_derivative(s.phi_in, x)
    flux_out = s.sigma_out * radial_derivative(s.phi_out, x)
    scale = np.abs(flux_in).max()
    assert np.abs(flux_out - flux_in).max() < 1e-8 * scale  # (36)_1
    assert np.abs(s.membrane_admittance * s.jump(x) - flux_in).max() < 1e-8 * scale  # (36)_2


def test_sphere_potential_is_harmonic_and_tends_to_the_applied_field():
    s = table3_sphere()
    inside, outside = 0.8 * s.radius * unit_vectors(20), 2.0 * s.radius * unit_vectors(20)
    assert np.abs(laplacian(s.phi_in, inside)).max() < 1e-6 * abs(s.A)
    assert np.abs(laplacian(s.phi_out, outside)).max() < 1e-6 * abs(s.field)
    far = 1e4 * s.radius * unit_vectors(5)
    np.testing.assert_allclose(gradient(s.phi_out, far, 1.0), [[0, 0, -s.field]] * 5, rtol=0, atol=1e-9)


@pytest.mark.parametrize("admittance, beta_over_e0", [(1e6, (0.5 - 0.05) / (0.5 + 2 * 0.05)), (1e-12, -0.5)])
def test_sphere_limits_bare_and_insulating_shell(admittance, beta_over_e0):
    s = SingleShellSphere(3.91, 0.1, 0.5, 0.05, admittance, 1.0, 1.0)
    assert s.beta / s.field == pytest.approx(beta_over_e0, rel=1e-6)


def test_exact_traction_equals_maxwell_stress_of_the_finite_difference_field():
    """sphere.traction is a closed form in (E_r, E_theta); here E = -grad Phi from each side and eq. (47)."""
    s = table3_sphere()
    n = unit_vectors(40)
    n = n * np.sign(n)  # the octant
    x = s.radius * n
    stress = [maxwell.maxwell_stress(-gradient(phi, x), eps)
              for phi, eps in ((s.phi_out, s.eps_out), (s.phi_in, s.eps_in))]
    traction = maxwell.membrane_traction_density(*stress, n)
    np.testing.assert_allclose(traction, s.traction(x), rtol=0, atol=1e-7 * np.abs(traction).max())


def test_side_field_from_the_jump_reproduces_the_exact_field():
    """E_tau from the surface gradient (50) plus E_n from the interface law (51) is the full field on each side."""
    s = table3_sphere()
    n = unit_vectors(30)
    x = s.radius * n
    for phi, sigma in ((s.phi_in, s.sigma_in), (s.phi_out, s.sigma_out)):
        E = maxwell.side_field(gradient(phi, x), n, s.jump(x), s.membrane_admittance, sigma)
        np.testing.assert_allclose(E, -gradient(phi, x), rtol=0, atol=1e-8 * abs(s.field))


# --- Maxwell stress ---------------------------------------------------------------------------------------------

def test_maxwell_stress_is_the_time_average_of_the_instantaneous_tensor_47():
    """<tau> = (1/T) int_0^T eps [e (x) e - |e|^2 I / 2] dt with e = Re(E exp(i omega t)) (eq. 43)."""
    E = RNG.normal(size=(6, 3)) + 1j * RNG.normal(size=(6, 3))
    eps = 3.7
    phases = np.exp(2j * np.pi * np.arange(8) / 8)  # 8 samples integrate trigonometric degree 2 exactly
    e = np.real(E[None] * phases[:, None, None])
    tau = eps * (np.einsum("tqi,tqj->tqij", e, e) - 0.5 * np.einsum("tqi,tqi->tq", e, e)[..., None, None] * np.eye(3))
    np.testing.assert_allclose(maxwell.maxwell_stress(E, eps), tau.mean(axis=0), rtol=1e-12, atol=1e-12)


def test_tangential_field_is_tangent_and_normal_traction_of_a_normal_field():
    n = unit_vectors(10)
    g = RNG.normal(size=(10, 3)) + 1j * RNG.normal(size=(10, 3))
    assert np.abs(np.einsum("qi,qi->q", maxwell.tangential_field(g, n), n)).max() < 1e-14
    # a purely normal field pulls along n with eps |E_n|^2 / 4
    E_n = RNG.normal(size=10) + 1j * RNG.normal(size=10)
    t = np.einsum("qij,qj->qi", maxwell.maxwell_stress(E_n[:, None] * n, 2.0), n)
    np.testing.assert_allclose(t, 0.5 * np.abs(E_n)[:, None] ** 2 * n, rtol=1e-12)
