"""Pointwise energy integrands of the shell (eqs. 20, 19, 22, 8) as functions of the local state s, with their
gradients (n_q, 6, 3) and Hessians (n_q, 6, 3, 6, 3; None unless with_hessian; added into `out` if given) in s;
times the d(xi) weight they give eqs. 28 and A.1.

Each integrand is a function phi(z) of a few scalar invariants z(s) (metric g_ab, area element a, the triple products
g_ab . (g_1 x g_2) and x . (g_1 x g_2)), so the chain rule grad = phi_k dz_k, Hess = phi_kl dz_k dz_l + phi_k d2z_k
replaces the tensor algebra of eqs. 9-14 and A.3-A.9.
"""
import numpy as np

from shell_iga.constitutive import (area_penalty_energy, helfrich_energy_density, plaquette_energy,
                                    wlc_link_energy)
from shell_iga.kinematics import G1, G2, G11, G12, G22, STATE_SLOTS, X, normal_and_area

_N_SLOTS = len(STATE_SLOTS)


def _skew(v):
    """Matrices [v]_x with [v]_x w = v x w, shape (n, 3, 3)."""
    zero = np.zeros(v.shape[0])
    return np.stack([np.stack([zero, -v[:, 2], v[:, 1]], axis=1),
                     np.stack([v[:, 2], zero, -v[:, 0]], axis=1),
                     np.stack([-v[:, 1], v[:, 0], zero], axis=1)], axis=1)


def _zeros_grad(s):
    return np.zeros(s.shape[:1] + (_N_SLOTS, 3))


def _zeros_hess(s):
    return np.zeros(s.shape[:1] + (_N_SLOTS, 3, _N_SLOTS, 3))


def _hessian_buffer(s, with_hessian, out):
    """Where the Hessian is accumulated: out (summing several terms without temporaries), a new array, or None."""
    if not with_hessian:
        return None
    return _zeros_hess(s) if out is None else out


def _triple_product(s, i, j, k):
    """t = s_i . (s_j x s_k) and its gradient."""
    grad = _zeros_grad(s)
    grad[:, i] = np.cross(s[:, j], s[:, k])
    grad[:, j] = np.cross(s[:, k], s[:, i])
    grad[:, k] = np.cross(s[:, i], s[:, j])
    return np.einsum("qk,qk->q", s[:, i], grad[:, i]), grad


def _add_triple_product_hessian(hess, coef, s, i, j, k):
    """hess += coef d2t/ds2 for t = s_i . (s_j x s_k): off-diagonal blocks [s_k]_x, [s_j]_x, [s_i]_x."""
    for (a, b), c, sign in (((i, j), k, -1.0), ((i, k), j, 1.0), ((j, k), i, -1.0)):
        block = sign * coef[:, None, None] * _skew(s[:, c])
        hess[:, a, :, b, :] += block
        hess[:, b, :, a, :] += np.swapaxes(block, 1, 2)


def _metric(s):
    """m = (g_11, g_12, g_22) with g_ab = g_a . g_b (n_q, 3) and gradients (n_q, 3, 6, 3)."""
    g1, g2 = s[:, G1], s[:, G2]
    m = np.stack([np.einsum("qk,qk->q", g1, g1), np.einsum("qk,qk->q", g1, g2),
                  np.einsum("qk,qk->q", g2, g2)], axis=1)
    dm = np.zeros(s.shape[:1] + (3, _N_SLOTS, 3))
    dm[:, 0, G1] = 2.0 * g1
    dm[:, 1, G1], dm[:, 1, G2] = g2, g1
    dm[:, 2, G2] = 2.0 * g2
    return m, dm


def _add_metric_hessian(hess, coef):
    """hess += coef_k d2m_k/ds2: 2 I on (g1, g1), I on (g1, g2) and (g2, g1), 2 I on (g2, g2)."""
    eye = np.eye(3)
    hess[:, G1, :, G1, :] += 2.0 * coef[:, 0, None, None] * eye
    hess[:, G1, :, G2, :] += coef[:, 1, None, None] * eye
    hess[:, G2, :, G1, :] += coef[:, 1, None, None] * eye
    hess[:, G2, :, G2, :] += 2.0 * coef[:, 2, None, None] * eye


def _area_element(s):
    """a = |g_1 x g_2| (eq. 2), the director g3 and the gradient of a (eq. 10_2)."""
    g3, a = normal_and_area(s)
    grad = _zeros_grad(s)
    grad[:, G1] = np.cross(s[:, G2], g3)
    grad[:, G2] = np.cross(g3, s[:, G1])
    return a, g3, grad


def _add_area_element_hessian(hess, coef, s, g3, a):
    """hess += coef d2a/ds2 (A.5_2): dn~^T (I - g3 g3) dn~ / a + g3 . d2n~, with dn~ = (-[g_2]_x, [g_1]_x)."""
    dn = np.concatenate([-_skew(s[:, G2]), _skew(s[:, G1])], axis=2)  # (n_q, 3, 6): n~ component, (slot, dof)
    projected = dn - np.einsum("qi,qj,qjb->qib", g3, g3, dn)
    block = np.matmul(np.swapaxes(dn, 1, 2), projected) * (coef / a)[:, None, None]
    block = block.reshape(-1, 2, 3, 2, 3)
    hess[:, G1:G2 + 1, :, G1:G2 + 1, :] += block
    cross = coef[:, None, None] * _skew(g3)  # g3 . (dg_1 x dg_2) = dg_1 . (-[g3]_x dg_2)
    hess[:, G1, :, G2, :] -= cross
    hess[:, G2, :, G1, :] += cross


def _add_outer(hess, dz, hess_phi, slots=slice(0, _N_SLOTS)):
    """hess += phi_kl dz_k (x) dz_l for invariants z with gradients dz (n_q, k, 6, 3) vanishing off `slots`."""
    flat = dz[:, :, slots].reshape(dz.shape[0], dz.shape[1], -1)
    n = flat.shape[2] // 3
    outer = np.matmul(np.swapaxes(flat, 1, 2), np.matmul(hess_phi, flat)).reshape(-1, n, 3, n, 3)
    hess[:, slots, :, slots, :] += outer


def _link_coefficients(ref):
    """c_psi with lam_psi^2 = g_ab e^a e^b = c_psi . (g_11, g_12, g_22) (eq. 7_1, since G_ab e^a e^b = 1)."""
    e = ref.link_contra
    return np.stack([e[..., 0] ** 2, 2.0 * e[..., 0] * e[..., 1], e[..., 1] ** 2], axis=-1)


def link_stretch_ratio(s, ref, params):
    """max over the three links of lam L_0 / L_max at every point; the WLC domain (16)_2 is ratio < 1."""
    m, _ = _metric(s)
    lam = np.sqrt(np.einsum("qlk,qk->ql", _link_coefficients(ref), m))
    return lam.max(axis=1) * params.x_0


def _areal_term(s, ref, energy_of_stretch, scale, hess):
    """Integrand scale * A * w(Lambda), Lambda = a / A (eq. 7_2), and its gradient; its Hessian is added to hess."""
    a, g3, da = _area_element(s)
    w, dw, d2w = energy_of_stretch(a / ref.A)
    grad = (scale * dw)[:, None, None] * da
    if hess is not None:
        _add_outer(hess, da[:, None], (scale * d2w / ref.A)[:, None, None], slice(G1, G2 + 1))
        _add_area_element_hessian(hess, scale * dw, s, g3, a)
    return scale * ref.A * w, grad


def membrane_point(s, ref, params, with_hessian=True, out=None):
    """Spectrin network integrand (sum_psi w_sl + w_tp) A / A_tp (eqs. 16, 17, 20) without the area term w_s.

    +inf (nan derivatives) at points where a link reaches L_max; see link_stretch_ratio.
    """
    m, dm = _metric(s)
    c = _link_coefficients(ref)
    lam = np.sqrt(np.einsum("qlk,qk->ql", c, m))
    w, dw, d2w = wlc_link_energy(lam, params)
    # h(t) = w_sl(sqrt t) with t = lam^2 linear in the metric
    h1 = dw / (2.0 * lam)
    scale = params.link_weight * ref.A / params.A_tp
    energy = scale * w.sum(axis=1)
    phi = scale[:, None] * np.einsum("ql,qlk->qk", h1, c)
    grad = np.einsum("qk,qkai->qai", phi, dm)
    hess = _hessian_buffer(s, with_hessian, out)
    if with_hessian:
        h2 = (d2w - dw / lam) / (4.0 * lam ** 2)
        _add_outer(hess, dm, scale[:, None, None] * np.einsum("ql,qlk,qlm->qkm", h2, c, c), slice(G1, G2 + 1))
        _add_metric_hessian(hess, phi)
    e_tp, g_tp = _areal_term(s, ref, lambda Lam: plaquette_energy(Lam, params), 1.0 / params.A_tp, hess)
    return energy + e_tp, grad + g_tp, hess


def area_point(s, ref, params, with_hessian=True, out=None):
    """Local area penalty integrand w_s A / A_tp (eqs. 19, 20)."""
    hess = _hessian_buffer(s, with_hessian, out)
    energy, grad = _areal_term(s, ref, lambda Lam: area_penalty_energy(Lam, params), 1.0 / params.A_tp, hess)
    return energy, grad, hess


def bending_point(s, ref, params, with_hessian=True, out=None):
    """Helfrich integrand w_b a = w_b Lambda A (eq. 22), J = G^ab chi_ab, K = det(chi_ab) / det(G_ab).

    With beta_ab = g_ab . (g_1 x g_2) and chi_ab = B_ab - beta_ab / a (eq. 6) the integrand phi(a, beta) =
    a w_b(B - beta / a) is positively 1-homogeneous, so its Hessian is P^T W P / a with P = [b | -I], b = beta / a.
    """
    a, g3, da = _area_element(s)
    beta, dbeta = zip(*(_triple_product(s, slot, G1, G2) for slot in (G11, G12, G22)))
    beta, dbeta = np.stack(beta, axis=1), np.stack(dbeta, axis=1)
    b = beta / a[:, None]
    G_inv, B = ref.metric_inv, ref.B
    chi = np.stack([B[:, 0, 0], B[:, 0, 1], B[:, 1, 1]], axis=1) - b
    c = np.stack([G_inv[:, 0, 0], 2.0 * G_inv[:, 0, 1], G_inv[:, 1, 1]], axis=1)
    det_G = np.linalg.det(ref.metric)
    J = np.einsum("qk,qk->q", c, chi)
    K = (chi[:, 0] * chi[:, 2] - chi[:, 1] ** 2) / det_G
    w, w_J, w_K = helfrich_energy_density(J, K, params)
    dK = np.stack([chi[:, 2], -2.0 * chi[:, 1], chi[:, 0]], axis=1) / det_G[:, None]
    w_chi = w_J[:, None] * c + w_K * dK
    phi_a = w + np.einsum("qk,qk->q", w_chi, b)
    phi_beta = -w_chi
    grad = phi_a[:, None, None] * da + np.einsum("qk,qkai->qai", phi_beta, dbeta)
    if not with_hessian:
        return a * w, grad, None
    d2K = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0]]) / det_G[:, None, None]
    W = params.k_c * np.einsum("qk,ql->qkl", c, c) + w_K * d2K
    P = np.concatenate([b[:, :, None], -np.broadcast_to(np.eye(3), (len(a), 3, 3))], axis=2)
    hess_phi = np.einsum("qka,qkl,qlb->qab", P, W, P) / a[:, None, None]
    dz = np.concatenate([da[:, None], dbeta], axis=1)
    hess = _hessian_buffer(s, True, out)
    _add_outer(hess, dz, hess_phi, slice(G1, G22 + 1))
    _add_area_element_hessian(hess, phi_a, s, g3, a)
    for k, slot in enumerate((G11, G12, G22)):
        _add_triple_product_hessian(hess, phi_beta[:, k], s, slot, G1, G2)
    return a * w, grad, hess


def volume_point(s, with_hessian=True):
    """Volume integrand x . (g_1 x g_2) / 3, whose d(xi)-integral is v (eq. 8)."""
    t, grad = _triple_product(s, X, G1, G2)
    if not with_hessian:
        return t / 3.0, grad / 3.0, None
    hess = _zeros_hess(s)
    _add_triple_product_hessian(hess, np.full(len(t), 1.0 / 3.0), s, X, G1, G2)
    return t / 3.0, grad / 3.0, hess
