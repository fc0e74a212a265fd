"""Pointwise energy integrands of the shell (eqs. 20, 19, 22, 8) as functions of the local state s, with their
gradients (n_q, 6, 3) and Hessians (n_q, 6, 3, 6, 3; None unless with_hessian; added into `out` if given) in s;
times the d(xi) weight they give eqs. 28 and A.1.

Every integrand is a function phi(z) of six scalar invariants of the state, z = (g_11, g_12, g_22, beta_11, beta_12,
beta_22): the metric g_ab = g_a . g_b and the triple products beta_ab = g_ab . (g_1 x g_2). The area element
a = |g_1 x g_2| (eq. 2) is itself a function of the metric, a^2 = g_11 g_22 - g_12^2, and is eliminated by the chain
rule (_eliminate_area_element). The volume integrand is the triple product t = x . (g_1 x g_2) (eq. 8). Then
grad = phi_k dz_k and Hess = phi_kl dz_k dz_l + phi_k d2z_k replace the tensor algebra of eqs. 9-14 and A.3-A.9, where
d2z_k is 2 I or I on the (g_a, g_b) blocks for the metric and a cross-product matrix [v]_x (with [v]_x w = v x w) on
the blocks of a triple product: the whole Hessian is a few outer products plus constant-pattern blocks.

Layouts. The public point functions take and return arrays over the points first (s: (n_q, 6, 3), slots as
kinematics.STATE_SLOTS). Internally vectors are component-major, (3, n_q), so that the pointwise algebra runs on
contiguous rows (LocalState), and the assembly gets the Hessian `packed` as (n_q, 6, 6, 6):
packed[q, a, c, b] = d2 phi / (d s_a[k] d s_b[l]) for the component pairs c = (k, l), k <= l, of COMPONENT_PAIRS;
the pair (l, k) of the slots (a, b) is the pair (k, l) of (b, a) by symmetry (expand_hessian restores the full one).
"""
from dataclasses import dataclass

import numpy as np

from shell_iga.constitutive import (area_penalty_energy, helfrich_energy_density, plaquette_energy,
                                    wlc_link_energy)
from shell_iga.kinematics import G1, G2, G11, G22, STATE_SLOTS, X

_N_SLOTS = len(STATE_SLOTS)
COMPONENT_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
"""The Cartesian component pairs (k, l), k <= l, kept by the packed Hessian."""
_K = np.array([k for k, _ in COMPONENT_PAIRS])
_L = np.array([l for _, l in COMPONENT_PAIRS])
_N_PAIRS = len(COMPONENT_PAIRS)

# Derivatives are first collected in y = (a, g_11, g_12, g_22, beta_11, beta_12, beta_22), then a is eliminated.
_AREA, _METRIC, _BETA = 0, slice(1, 4), slice(4, 7)
_D2_DET = np.array([[0.0, 0.0, 1.0], [0.0, -2.0, 0.0], [1.0, 0.0, 0.0]])
"""Hessian of det(g_ab) = g_11 g_22 - g_12^2 in (g_11, g_12, g_22); also d2K/dchi2 times det G (eq. 22)."""


def _dot(u, v):
    """u . v of component-major vectors (..., 3, n)."""
    return u[..., 0, :] * v[..., 0, :] + u[..., 1, :] * v[..., 1, :] + u[..., 2, :] * v[..., 2, :]


def _cross(u, v):
    """u x v of component-major vectors (..., 3, n)."""
    u0, u1, u2 = u[..., 0, :], u[..., 1, :], u[..., 2, :]
    v0, v1, v2 = v[..., 0, :], v[..., 1, :], v[..., 2, :]
    return np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-2)


def _add_skew(block, v, coef=1.0):
    """block += coef [v]_x for a (3, 3, n) block and a (3, n) vector."""
    cv = coef * v
    block[0, 1] -= cv[2]
    block[0, 2] += cv[1]
    block[1, 2] -= cv[0]
    block[1, 0] += cv[2]
    block[2, 0] -= cv[1]
    block[2, 1] += cv[0]


def _add_identity(block, coef):
    for k in range(3):
        block[k, k] += coef


class LocalState:
    """The local state at the points, component-major, with the invariants every term shares.

    s: (6, 3, n) slots as STATE_SLOTS; normal: n~ = g_1 x g_2 = a g3 (3, n); a = |n~| (n,);
    metric: (g_11, g_12, g_22) (3, n); beta: (beta_11, beta_12, beta_22) = g_ab . n~ (3, n).
    """

    def __init__(self, s):
        self.s = np.ascontiguousarray(np.moveaxis(np.asarray(s, dtype=float), 0, -1))
        g1, g2 = self.s[G1], self.s[G2]
        self.normal = _cross(g1, g2)
        self.a = np.sqrt(_dot(self.normal, self.normal))
        self.metric = np.stack([_dot(g1, g1), _dot(g1, g2), _dot(g2, g2)])
        self._beta = None

    @property
    def n(self):
        return self.a.shape[0]

    @property
    def beta(self):
        if self._beta is None:
            self._beta = _dot(self.s[G11:G22 + 1], self.normal)
        return self._beta

    def points(self, chunk):
        """The LocalState of the points chunk (a slice): views of this one's arrays."""
        part = object.__new__(LocalState)
        part.s, part.normal, part.a = self.s[..., chunk], self.normal[:, chunk], self.a[chunk]
        part.metric = self.metric[:, chunk]
        part._beta = None if self._beta is None else self._beta[:, chunk]
        return part

    def triple_product(self, slot):
        """s_slot . (g_1 x g_2): beta_ab for the slots g_ab, eq. 8's x . (g_1 x g_2) for x."""
        return _dot(self.s[slot], self.normal)


@dataclass(frozen=True)
class PointConstants:
    """The reference-only data of the integrands at the points, component-major (computed once per patch).

    A (n,); link_c (3, 3, n): lam_psi^2 = link_c[psi] . (g_11, g_12, g_22) (eq. 7_1, since G_ab e^a e^b = 1) and
    link_cc (3, 3, 3, n) its outer products; curvature (3, n): (B_11, B_12, B_22); trace_c (3, n):
    (G^11, 2 G^12, G^22), so J = trace_c . chi, and trace_cc its outer products; det_G (n,).
    """

    A: np.ndarray
    link_c: np.ndarray
    link_cc: np.ndarray
    curvature: np.ndarray
    trace_c: np.ndarray
    trace_cc: np.ndarray
    det_G: np.ndarray


def constants_of_points(const, chunk):
    """The PointConstants of the points chunk (a slice): views of const's arrays."""
    return PointConstants(*(getattr(const, f)[..., chunk] for f in const.__dataclass_fields__))


def point_constants(ref):
    """PointConstants of a ReferenceGeometry."""
    e = ref.link_contra
    link_c = np.moveaxis(np.stack([e[..., 0] ** 2, 2.0 * e[..., 0] * e[..., 1], e[..., 1] ** 2], axis=-1), 0, -1)
    G_inv, B = ref.metric_inv, ref.B
    trace_c = np.stack([G_inv[:, 0, 0], 2.0 * G_inv[:, 0, 1], G_inv[:, 1, 1]])
    return PointConstants(
        A=np.ascontiguousarray(ref.A), link_c=np.ascontiguousarray(link_c),
        link_cc=link_c[:, :, None] * link_c[:, None, :], curvature=np.stack([B[:, 0, 0], B[:, 0, 1], B[:, 1, 1]]),
        trace_c=trace_c, trace_cc=trace_c[:, None] * trace_c[None, :], det_G=np.linalg.det(ref.metric))


class _Derivatives:
    """First (7, n) and, for order 2, second (7, 7, n) derivatives of a summed integrand in y = (a, m, beta)."""

    def __init__(self, n, order):
        self.order = order
        self.d1 = np.zeros((7, n)) if order >= 1 else None
        self.d2 = np.zeros((7, 7, n)) if order >= 2 else None


def _spectrin_links(st, const, params, d):
    """sum_psi w_sl(lam_psi) link_weight A / A_tp (eqs. 16, 20), a function of the metric: lam^2 = c_psi . m."""
    lam = np.sqrt(_dot(const.link_c, st.metric))  # (3 links, n)
    w, dw, d2w = wlc_link_energy(lam, params)
    scale = params.link_weight / params.A_tp * const.A
    if d.order >= 1:
        # h(t) = w_sl(sqrt t) with t = lam^2 linear in the metric
        h1 = dw / (2.0 * lam)
        d.d1[_METRIC] += scale * np.einsum("lq,lkq->kq", h1, const.link_c)
    if d.order >= 2:
        h2 = (d2w - dw / lam) / (4.0 * lam ** 2)
        d.d2[_METRIC, _METRIC] += scale * np.einsum("lq,lkmq->kmq", h2, const.link_cc)
    return scale * w.sum(axis=0)


def _areal(st, const, energy_of_stretch, scale, d):
    """scale * A * w(Lambda), Lambda = a / A (eq. 7_2), as a function of a."""
    w, dw, d2w = energy_of_stretch(st.a / const.A)
    if d.order >= 1:
        d.d1[_AREA] += scale * dw
    if d.order >= 2:
        d.d2[_AREA, _AREA] += scale * d2w / const.A
    return scale * const.A * w


def _helfrich(st, const, params, d):
    """Helfrich integrand w_b a = w_b Lambda A (eq. 22), J = G^ab chi_ab, K = det(chi_ab) / det(G_ab).

    With beta_ab = g_ab . (g_1 x g_2) and chi_ab = B_ab - beta_ab / a (eq. 6) the integrand phi(a, beta) =
    a w_b(B - beta / a) is positively 1-homogeneous, so its Hessian is P^T W P / a with P = [b | -I], b = beta / a.
    """
    a = st.a
    b = st.beta / a
    chi = const.curvature - b
    J = (const.trace_c * chi).sum(axis=0)
    K = (chi[0] * chi[2] - chi[1] ** 2) / const.det_G
    w, w_J, w_K = helfrich_energy_density(J, K, params)
    if d.order >= 1:
        dK = np.stack([chi[2], -2.0 * chi[1], chi[0]]) / const.det_G
        w_chi = w_J * const.trace_c + w_K * dK
        d.d1[_AREA] += w + (w_chi * b).sum(axis=0)
        d.d1[_BETA] -= w_chi
    if d.order >= 2:
        W = params.k_c * const.trace_cc + (w_K / const.det_G) * _D2_DET[:, :, None]
        Wb = (W * b[None]).sum(axis=1)
        d.d2[_AREA, _AREA] += (b * Wb).sum(axis=0) / a
        d.d2[_AREA, _BETA] -= Wb / a
        d.d2[_BETA, _AREA] -= Wb / a
        d.d2[_BETA, _BETA] += W / a
    return a * w


def _eliminate_area_element(st, d):
    """(phi_z (6, n), phi_zz (6, 6, n) or None) in z = (m, beta) of phi(a(m), m, beta), a = sqrt(det m):
    a_m = d det / (2 a) and a_mm = d2 det / (2 a) - a_m a_m / a."""
    m11, m12, m22 = st.metric
    a_m = np.stack([m22, -2.0 * m12, m11]) / (2.0 * st.a)
    phi = d.d1[1:].copy()
    phi[:3] += d.d1[_AREA] * a_m
    if d.order < 2:
        return phi, None
    Phi = d.d2[1:, 1:].copy()
    Phi[:3] += a_m[:, None] * d.d2[_AREA, 1:]
    Phi[:, :3] += d.d2[1:, _AREA, None] * a_m
    Phi[:3, :3] += (d.d2[_AREA, _AREA] - d.d1[_AREA] / st.a) * a_m[:, None] * a_m \
        + (d.d1[_AREA] / (2.0 * st.a)) * _D2_DET[:, :, None]
    return phi, Phi


def _chain_rule(st, phi, Phi, volume_coef):
    """Gradient (6, 3, n) and packed Hessian (n, 6, 6, 6) (None without Phi) in s of an integrand with derivatives
    phi, Phi in z = (m, beta), plus volume_coef * x . (g_1 x g_2).

    The triple-product slots g_11, g_12, g_22, x enter only through w = sum_T psi_T s_T (psi = phi_beta,
    volume_coef): grad_g1 = 2 phi_11 g_1 + phi_12 g_2 + g_2 x w, grad_g2 = phi_12 g_1 + 2 phi_22 g_2 + w x g_1,
    grad_T = psi_T g_1 x g_2; d2/dg_1 dg_2 of the triple products is -[w]_x.
    """
    s, normal = st.s, st.normal
    g1, g2, gab = s[G1], s[G2], s[G11:G22 + 1]
    psi = phi[3:]
    w = np.einsum("kq,kiq->iq", psi, gab)
    if volume_coef:
        w += volume_coef * s[X]
    grad = np.empty_like(s)
    grad[X] = volume_coef * normal
    grad[G1] = 2.0 * phi[0] * g1 + phi[1] * g2 + _cross(g2, w)
    grad[G2] = phi[1] * g1 + 2.0 * phi[2] * g2 + _cross(w, g1)
    grad[G11:] = psi[:, None] * normal
    if Phi is None:
        return grad, None
    # dz on g_1 and on g_2 (3, n) by invariant (None where zero); on g_ab only d beta_ab = g_1 x g_2
    dz1 = (2.0 * g1, g2, None, *_cross(g2, gab))
    dz2 = (None, g1, 2.0 * g2, *_cross(gab, g1))
    Y1, Y2 = _contract(Phi, dz1), _contract(Phi, dz2)  # Y_i = Phi_ij dz_j, (6, 3, n)
    H11, H12, H22 = _outer_sum(dz1, Y1), _outer_sum(dz1, Y2), _outer_sum(dz2, Y2)
    _add_identity(H11, 2.0 * phi[0])
    _add_identity(H12, phi[1])
    _add_skew(H12, w, -1.0)
    _add_identity(H22, 2.0 * phi[2])
    H1T = Y1[3:, :, None] * normal  # the (g_1, g_ab) blocks, (3, 3, 3, n)
    H2T = Y2[3:, :, None] * normal
    for t in range(3):
        _add_skew(H1T[t], g2, psi[t])
        _add_skew(H2T[t], g1, -psi[t])

    # assembled component-major, (a, c, b, n), then made point-major once (point_major); every block is written
    # below, so only the blocks no invariant reaches are zeroed (np.zeros of the whole: 1.9 of 45 ms, 40 x 40)
    P = np.empty((_N_SLOTS, _N_PAIRS, _N_SLOTS, st.n))
    P[X, :, X] = 0.0
    P[X, :, G11:] = 0.0
    P[G11:, :, X] = 0.0
    _put_block(P, G1, G1, H11)
    _put_block(P, G1, G2, H12)
    _put_block(P, G2, G2, H22)
    P[G1, :, G11:] = H1T[:, _K, _L].swapaxes(0, 1)
    P[G11:, :, G1] = H1T[:, _L, _K]
    P[G2, :, G11:] = H2T[:, _K, _L].swapaxes(0, 1)
    P[G11:, :, G2] = H2T[:, _L, _K]
    # (g_ab, g_cd) blocks: phi_beta_ab,beta_cd n~ n~^T
    np.multiply(Phi[3:, None, 3:], (normal[_K] * normal[_L])[:, None], out=P[G11:, :, G11:])
    HX1, HX2 = np.zeros((3, 3, st.n)), np.zeros((3, 3, st.n))
    if volume_coef:
        _add_skew(HX1, g2, -volume_coef)
        _add_skew(HX2, g1, volume_coef)
    _put_block(P, X, G1, HX1)
    _put_block(P, X, G2, HX2)
    return grad, point_major(P)


TRANSPOSE_ROWS = 12
"""Rows of the component-major Hessian moved to point-major per copy in point_major. One copy of all 216 rows
strides through the 4096-point block one cache line per element; blocks of 12 rows write 12 consecutive doubles
per point. Measured on (216, 4096): one copy 3.5 ms, blocks of 6 / 8 / 12 / 18 / 36 rows 2.0 / 1.7 / 1.2 / 1.8 /
3.1 ms."""


def point_major(P):
    """P (a, c, b, n) as a C-contiguous (n, a, c, b), copied TRANSPOSE_ROWS rows at a time."""
    rows = P.reshape(-1, P.shape[-1])
    out = np.empty(rows.shape[::-1])
    for i in range(0, len(rows), TRANSPOSE_ROWS):
        out[:, i:i + TRANSPOSE_ROWS] = rows[i:i + TRANSPOSE_ROWS].T
    return out.reshape(P.shape[-1], *P.shape[:-1])


def _contract(Phi, dz):
    """Y_i = sum_j Phi_ij dz_j for (6, 6, n) Phi and vectors dz_j (3, n) or None (zero).

    Summed per component into Y's rows, the same products in the same order as whole (6, 3, n) terms, without their
    temporaries: 0.52 against 1.79 ms on 4096 points."""
    (j0, v0), *rest = ((j, v) for j, v in enumerate(dz) if v is not None)
    Y = np.empty((Phi.shape[0], 3, Phi.shape[-1]))
    for k in range(3):
        y = Y[:, k]
        np.multiply(Phi[:, j0], v0[k], out=y)
        for j, v in rest:
            y += Phi[:, j] * v[k]
    return Y


def _outer_sum(dz, Y):
    """sum_i dz_i Y_i^T, (3, 3, n), over the non-zero dz_i; per row as _contract: 0.14 against 0.48 ms on 4096
    points, bit for bit."""
    (v0, y0), *rest = ((v, Y[i]) for i, v in enumerate(dz) if v is not None)
    H = np.empty((3, 3, Y.shape[-1]))
    for k in range(3):
        h = H[k]
        np.multiply(v0[k], y0, out=h)
        for v, y in rest:
            h += v[k] * y
    return H


def _put_block(P, a, b, block):
    """P[a, :, b] <- the (3, 3, n) block d2/ds_a ds_b (a <= b; of a diagonal block only the upper triangle is read)
    and P[b, :, a] <- its transpose."""
    P[a, :, b] = block[_K, _L]
    if a != b:
        P[b, :, a] = block[_L, _K]


def _expansion_index():
    index = np.empty((_N_SLOTS, 3, _N_SLOTS, 3), dtype=np.intp)
    pair = {kl: c for c, kl in enumerate(COMPONENT_PAIRS)}
    for a in range(_N_SLOTS):
        for k in range(3):
            for b in range(_N_SLOTS):
                for l in range(3):
                    if k <= l:
                        index[a, k, b, l] = np.ravel_multi_index((a, pair[k, l], b), (_N_SLOTS, _N_PAIRS, _N_SLOTS))
                    else:
                        index[a, k, b, l] = np.ravel_multi_index((b, pair[l, k], a), (_N_SLOTS, _N_PAIRS, _N_SLOTS))
    return index.ravel()


_EXPANSION = _expansion_index()


def expand_hessian(packed):
    """The full Hessian (n_q, 6, 3, 6, 3) of a packed one (n_q, 6, 6, 6)."""
    n = packed.shape[0]
    return packed.reshape(n, -1)[:, _EXPANSION].reshape(n, _N_SLOTS, 3, _N_SLOTS, 3)


LOCAL_TERMS = ("membrane", "area", "bending")


def local_terms(st, const, params, terms, order, volume_coef=0.0):
    """The integrands of the local terms (a subset of LOCAL_TERMS) at LocalState st.

    Returns ({term: energy (n,)}, gradient (6, 3, n) or None, packed Hessian (n, 6, 6, 6) or None): order 0 gives
    energies only, 1 adds the gradient, 2 the Hessian, of the sum of the terms plus volume_coef * x . (g_1 x g_2).
    """
    d = _Derivatives(st.n, order)
    energies = {}
    for term in terms:
        if term == "membrane":
            energies[term] = _spectrin_links(st, const, params, d) + _areal(
                st, const, lambda Lam: plaquette_energy(Lam, params), 1.0 / params.A_tp, d)
        elif term == "area":
            energies[term] = _areal(st, const, lambda Lam: area_penalty_energy(Lam, params), 1.0 / params.A_tp, d)
        elif term == "bending":
            energies[term] = _helfrich(st, const, params, d)
        else:
            raise ValueError(f"terms: unknown {term!r}, expected a subset of {LOCAL_TERMS}")
    if order < 1:
        return energies, None, None
    phi, Phi = _eliminate_area_element(st, d)
    grad, packed = _chain_rule(st, phi, Phi, volume_coef)
    return energies, grad, packed


def _point(term, s, ref, params, with_hessian, out):
    st = LocalState(s)
    energies, grad, packed = local_terms(st, point_constants(ref), params, (term,), 2 if with_hessian else 1)
    return energies[term], np.ascontiguousarray(np.moveaxis(grad, -1, 0)), _hessian_out(packed, out)


def _hessian_out(packed, out):
    if packed is None:
        return None
    hess = expand_hessian(packed)
    if out is None:
        return hess
    out += hess
    return out


def link_stretch_ratio(s, ref, params):
    """max over the three links of lam L_0 / L_max at every point; the WLC domain (16)_2 is ratio < 1."""
    return link_stretch_ratio_local(LocalState(s), point_constants(ref), params)


def link_stretch_ratio_local(st, const, params):
    """link_stretch_ratio at a LocalState with precomputed PointConstants."""
    return np.sqrt(_dot(const.link_c, st.metric).max(axis=0)) * params.x_0


def membrane_point(s, ref, params, with_hessian=True, out=None):
    """Spectrin network integrand (sum_psi w_sl + w_tp) A / A_tp (eqs. 16, 17, 20) without the area term w_s.

    +inf (nan derivatives) at points where a link reaches L_max; see link_stretch_ratio.
    """
    return _point("membrane", s, ref, params, with_hessian, out)


def area_point(s, ref, params, with_hessian=True, out=None):
    """Local area penalty integrand w_s A / A_tp (eqs. 19, 20)."""
    return _point("area", s, ref, params, with_hessian, out)


def bending_point(s, ref, params, with_hessian=True, out=None):
    """Helfrich integrand w_b a = w_b Lambda A (eq. 22), J = G^ab chi_ab, K = det(chi_ab) / det(G_ab); see _helfrich."""
    return _point("bending", s, ref, params, with_hessian, out)


def volume_gradient(st):
    """Gradient (6, 3, n) of the volume integrand x . (g_1 x g_2) / 3 (eq. 8) at LocalState st."""
    x, g1, g2 = st.s[X], st.s[G1], st.s[G2]
    grad = np.zeros_like(st.s)
    grad[X] = st.normal / 3.0
    grad[G1] = _cross(g2, x) / 3.0
    grad[G2] = _cross(x, g1) / 3.0
    return grad


def volume_point(s, with_hessian=True):
    """Volume integrand x . (g_1 x g_2) / 3, whose d(xi)-integral is v (eq. 8)."""
    st = LocalState(s)
    zero = np.zeros((6, st.n))
    grad, packed = _chain_rule(st, zero, np.zeros((6, 6, st.n)) if with_hessian else None, 1.0 / 3.0)
    return st.triple_product(X) / 3.0, np.ascontiguousarray(np.moveaxis(grad, -1, 0)), _hessian_out(packed, None)


def membrane_tension(s, ref, params, terms=("membrane", "area")):
    """Mean in-plane Cauchy tension (N_11 + N_22) / 2 [pN/um] of the in-plane terms at the points of s.

    With W their integrand per parametric area, a function of g_1 and g_2, the membrane stress resultant per current
    area is N = (1/a) sum_a dW/dg_a (x) g_a (a = |g_1 x g_2|), so tr N = (1/a) sum_a dW/dg_a . g_a.
    """
    st = LocalState(s)
    in_plane = tuple(t for t in terms if t in ("membrane", "area"))
    _, grad, _ = local_terms(st, point_constants(ref), params, in_plane, 1)
    work = sum(_dot(grad[slot], np.moveaxis(s[:, slot], -1, 0)) for slot in (G1, G2))
    return 0.5 * work / np.linalg.norm(np.cross(s[:, G1], s[:, G2]), axis=1)
