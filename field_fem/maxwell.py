"""Membrane electric field from one side's potential (eqs. 49-51) and the time-averaged Maxwell traction (45, 47)."""
import numpy as np


def tangential_field(grad_phi, normals):
    """E_tau = -(I - n n) grad Phi (eqs. 40, 50): the surface gradient needs only this side's Phi on the surface."""
    return -(grad_phi - np.einsum("qi,qi->q", grad_phi, normals)[:, None] * normals)


def normal_field(jump, admittance, sigma):
    """E_n = -(Y / sigma*) [[Phi]] (eq. 51): from the interface law (36)_2, more accurate than d Phi / dn."""
    return -(admittance / sigma) * jump


def side_field(grad_phi, normals, jump, admittance, sigma):
    """E = E_tau + E_n n (eq. 49) on one side of the membrane, (n, 3) complex."""
    return tangential_field(grad_phi, normals) + normal_field(jump, admittance, sigma)[:, None] * normals


def maxwell_stress(E, eps):
    """<tau> = eps / 4 [(E (x) conj E + conj E (x) E) - |E|^2 I] (eq. 47), (n, 3, 3) real symmetric, in Pa."""
    outer = np.einsum("qi,qj->qij", E, np.conj(E))
    magnitude = np.einsum("qi,qi->q", E, np.conj(E)).real
    return 0.25 * eps * (2.0 * outer.real - magnitude[:, None, None] * np.eye(3))


def membrane_traction_density(stress_out, stress_in, normals):
    """f_gamma = [[<tau> n]] = <tau>_out n - <tau>_in n (eq. 45), (n, 3) in Pa."""
    return np.einsum("qij,qj->qi", stress_out - stress_in, normals)


def interface_samples(sides, normals, admittance, sigma_in, sigma_out, eps_in, eps_out):
    """Jump, both sides' fields (eq. 49) and f_gamma (eq. 45) from each side's (Phi, grad Phi) on the membrane:
    sides = {"in": (phi, grad), "out": (phi, grad)}; grad may be the full or only the surface gradient."""
    jump = sides["out"][0] - sides["in"][0]
    e_in = side_field(sides["in"][1], normals, jump, admittance, sigma_in)
    e_out = side_field(sides["out"][1], normals, jump, admittance, sigma_out)
    traction = membrane_traction_density(maxwell_stress(e_out, eps_out), maxwell_stress(e_in, eps_in), normals)
    return {"jump": jump, "phi_in": sides["in"][0], "phi_out": sides["out"][0], "e_in": e_in, "e_out": e_out,
            "traction": traction}
