"""RBC membrane law (eqs. 15-25, Table 2): worm-like-chain spectrin links, plaquette and area terms homogenised by
the Cauchy-Born rule, Helfrich bending and the enclosed-volume penalty, each with its first and second derivatives.
"""
from dataclasses import dataclass

import numpy as np

K_BOLTZMANN = 1.380649e-5
"""Boltzmann constant in pN um / K."""

LINK_ANGLES = (0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0)
"""Polar angles psi of the three spectrin link directions of the unit cell (Figure 1c)."""


@dataclass(frozen=True)
class ParameterSet:
    """One row of Table 2 (lengths in um, T in K) and the reading of eq. 20's link count.

    links_per_triangle = 1.5: each link of the regular network is shared by two triangles, so eq. 20's sum over the
    three directions of one triangle carries the weight 1/2 (the network reading, Fedosov's C_q);
    links_per_triangle = 3: eq. 20 taken literally, every triangle owns its three links.
    """

    L_max: float
    L_0: float
    p: float
    q: float
    T: float
    beta_k_c: float = 48.9
    k_g_over_k_c: float = -4.0 / 3.0
    beta_A_tp_k_s: float = 263.3
    beta_V_k_v: float = 1.34e8
    links_per_triangle: float = 1.5

    def __post_init__(self):
        for name in ("L_max", "L_0", "p", "q", "T", "beta_k_c", "beta_A_tp_k_s", "beta_V_k_v"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.L_0 < self.L_max:
            raise ValueError(f"L_0 must be below L_max = {self.L_max}, got {self.L_0}")
        if self.links_per_triangle not in (1.5, 3.0):
            raise ValueError(f"links_per_triangle must be 1.5 or 3, got {self.links_per_triangle}")

    @property
    def k_B_T(self):
        return K_BOLTZMANN * self.T

    @property
    def x_0(self):
        return self.L_0 / self.L_max

    @property
    def A_tp(self):
        return np.sqrt(3.0) / 4.0 * self.L_0 ** 2

    @property
    def link_weight(self):
        """Weight of each of the three link directions in the energy of one triangle (eq. 20)."""
        return self.links_per_triangle / 3.0

    @property
    def k_c(self):
        return self.beta_k_c * self.k_B_T

    @property
    def k_g(self):
        return self.k_g_over_k_c * self.k_c

    @property
    def k_s(self):
        return self.beta_A_tp_k_s * self.k_B_T / self.A_tp

    def k_v(self, V):
        """Volume penalty k_v for the full-cell reference volume V [um^3] (Table 2: beta V k_v)."""
        if not V > 0:
            raise ValueError(f"V must be positive, got {V}")
        return self.beta_V_k_v * self.k_B_T / V


def _table2(L_max_nm, L_0_nm, p_nm):
    return ParameterSet(L_max=1e-3 * L_max_nm, L_0=1e-3 * L_0_nm, p=1e-3 * p_nm, q=1.0, T=296.0)


PARAMETER_SETS = {
    "set1": _table2(166.1, 75.5, 18.7),
    "set2": _table2(238.0, 75.0, 7.5),
    "set3": _table2(238.0, 87.0, 8.5),
    "set4": _table2(238.0, 91.0, 9.5),
}


def wlc_link_energy(lam, params):
    """Worm-like-chain energy of one spectrin link at stretch lam (eq. 16) and its first two lam-derivatives.

    With x = lam L_0 / L_max, w_sl = k_B T L_max / (4 p) (3 x^2 - 2 x^3) / (1 - x); +inf (and nan derivatives)
    where x >= 1, outside the domain (16)_2.
    """
    lam = np.asarray(lam, dtype=float)
    x = lam * params.x_0
    inside = x < 1.0
    xs = np.where(inside, x, 0.0)
    scale = params.k_B_T * params.L_max / (4.0 * params.p)
    one_minus = 1.0 - xs
    w = scale * (3.0 * xs ** 2 - 2.0 * xs ** 3) / one_minus
    # d/dx of (3x^2 - 2x^3)/(1-x) = 1/(1-x)^2 - 1 + 4x; once more: 2/(1-x)^3 + 4.
    dw = scale * params.x_0 * (1.0 / one_minus ** 2 - 1.0 + 4.0 * xs)
    d2w = scale * params.x_0 ** 2 * (2.0 / one_minus ** 3 + 4.0)
    return np.where(inside, w, np.inf), np.where(inside, dw, np.nan), np.where(inside, d2w, np.nan)


def plaquette_constant(params):
    """C_q of eq. 17 from the stress-free condition d w_m / d eps = 0 at eps = 0 (replaces eq. 18, see below).

    At eps = 0, d lam_e / d eps = e (x) e, d Lambda / d eps = I and sum_psi e (x) e = 3/2 I, so
    link_weight * 3/2 * w_sl'(1) = q C_q / A_tp^q. With links_per_triangle = 1.5 this is Fedosov's
    C_q = sqrt(3) A_tp^(q+1) k_B T (4 x0^2 - 9 x0 + 6) / (4 p L_max q (1 - x0)^2); eq. 18 as printed is neither.
    """
    _, dw_sl, _ = wlc_link_energy(1.0, params)
    return params.link_weight * 1.5 * dw_sl * params.A_tp ** params.q / params.q


def plaquette_energy(Lam, params):
    """Plaquette energy w_tp = C_q / (Lambda A_tp)^q (eq. 17) and its first two Lambda-derivatives."""
    Lam = np.asarray(Lam, dtype=float)
    q = params.q
    w = plaquette_constant(params) / (Lam * params.A_tp) ** q
    return w, -q * w / Lam, q * (q + 1.0) * w / Lam ** 2


def area_penalty_energy(Lam, params):
    """Local area penalty w_s = k_s A_tp (Lambda - 1)^2 / 2 (eq. 19) and its first two Lambda-derivatives."""
    Lam = np.asarray(Lam, dtype=float)
    k = params.k_s * params.A_tp
    return 0.5 * k * (Lam - 1.0) ** 2, k * (Lam - 1.0), np.full_like(Lam, k)


def membrane_energy_density(eps, params, angle=0.0):
    """w_m (eq. 20), n = d w_m / d eps (eq. 21) and d^2 w_m / d eps^2 (A.2) for a homogeneous strain.

    eps: (..., 2, 2) symmetric Green-Lagrange strain in an orthonormal frame; the links lie at angle + psi.
    Returns w_m (...), n (..., 2, 2) and the tangent moduli (..., 2, 2, 2, 2), all per unit reference area.
    """
    eps = np.asarray(eps, dtype=float)
    if eps.shape[-2:] != (2, 2):
        raise ValueError(f"eps must have shape (..., 2, 2), got {eps.shape}")
    C = np.eye(2) + 2.0 * eps
    Lam = np.sqrt(np.linalg.det(C))
    C_inv = np.linalg.inv(C)
    w_tp, dw_tp, d2w_tp = plaquette_energy(Lam, params)
    w_s, dw_s, d2w_s = area_penalty_energy(Lam, params)
    # Lambda = sqrt(det C): d Lambda = Lambda C^-1, d(Lambda C^-1) = Lambda (C^-1 (x) C^-1 - 2 C^-1 [x] C^-1).
    dLam = Lam[..., None, None] * C_inv
    sym = np.einsum("...ik,...jl->...ijkl", C_inv, C_inv) + np.einsum("...il,...jk->...ijkl", C_inv, C_inv)
    d2Lam = Lam[..., None, None, None, None] * (np.einsum("...ij,...kl->...ijkl", C_inv, C_inv) - sym)
    dw_area = (dw_tp + dw_s)[..., None, None]
    w = w_tp + w_s
    n = dw_area * dLam
    c = (d2w_tp + d2w_s)[..., None, None, None, None] * np.einsum("...ij,...kl->...ijkl", dLam, dLam) \
        + dw_area[..., None, None] * d2Lam
    for psi in LINK_ANGLES:
        e = np.array([np.cos(angle + psi), np.sin(angle + psi)])
        ee = np.outer(e, e)
        lam = np.sqrt(1.0 + 2.0 * np.einsum("...ij,ij->...", eps, ee))  # eq. 7_1
        w_sl, dw_sl, d2w_sl = wlc_link_energy(lam, params)
        # d lam / d eps = e e / lam, d^2 lam / d eps^2 = -(e e)(e e) / lam^3
        w = w + params.link_weight * w_sl
        n = n + params.link_weight * (dw_sl / lam)[..., None, None] * ee
        c = c + params.link_weight * ((d2w_sl - dw_sl / lam) / lam ** 2)[..., None, None, None, None] \
            * np.einsum("ij,kl->ijkl", ee, ee)
    return w / params.A_tp, n / params.A_tp, c / params.A_tp


def small_strain_moduli(params, angle=0.0):
    """Shear and area moduli (pN/um = uN/m) of the linearised law at eps = 0, with links at angle + psi.

    For an isotropic 2D law c_ijkl = lambda d_ij d_kl + mu (d_ik d_jl + d_il d_jk): mu = c_1212 and the area
    modulus K = lambda + mu = (c_1111 + c_1122) / 2.
    """
    _, _, c = membrane_energy_density(np.zeros((2, 2)), params, angle)
    return c[0, 1, 0, 1], 0.5 * (c[0, 0, 0, 0] + c[0, 0, 1, 1])


def helfrich_energy_density(J, K, params):
    """Helfrich bending energy w_b = k_c J^2 / 2 + k_g K (eq. 22) and its partial derivatives in J and K."""
    J = np.asarray(J, dtype=float)
    return 0.5 * params.k_c * J ** 2 + params.k_g * np.asarray(K, dtype=float), params.k_c * J, params.k_g


def volume_penalty_energy(v, V, k_v):
    """Volume penalty W_v = k_v (v - V)^2 / (2 V) (eq. 24), the pressure p = dW_v/dv (eq. 25) and dp/dv (A.2)."""
    if not V > 0:
        raise ValueError(f"V must be positive, got {V}")
    return 0.5 * k_v / V * (v - V) ** 2, k_v / V * (v - V), k_v / V
