"""Gauss quadrature over the non-empty knot spans of a NURBS patch, with the rational basis tabulated at the points."""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SurfaceQuadrature:
    """Quadrature points flattened over all elements; weight is the parametric measure d(xi) (times A gives dGamma)."""

    ctrl: np.ndarray
    R: np.ndarray
    dR: np.ndarray
    ddR: np.ndarray
    weight: np.ndarray
    uv: np.ndarray
    element: np.ndarray


def _pair(n_gauss, surface):
    if n_gauss is None:
        return tuple(p + 1 for p in surface.degree)
    pair = tuple(np.broadcast_to(np.asarray(n_gauss, dtype=int), (2,)))
    if min(pair) < 1:
        raise ValueError(f"n_gauss must be >= 1, got {n_gauss}")
    return pair


def gauss_rule(breaks, n):
    """Gauss points and weights on each interval of `breaks`: arrays (n_intervals, n) (field_iga's rule too)."""
    x, w = np.polynomial.legendre.leggauss(int(n))
    breaks = np.asarray(breaks, float)
    a, b = breaks[:-1, None], breaks[1:, None]
    return 0.5 * (a + b) + 0.5 * (b - a) * x, 0.5 * (b - a) * w


def _tabulate(surface, breaks_u, breaks_v, n_gauss):
    """Tensor Gauss rule over the rectangles of breaks_u x breaks_v, ordered rectangle by rectangle."""
    nu, nv = n_gauss
    xu, wu = gauss_rule(breaks_u, nu)
    xv, wv = gauss_rule(breaks_v, nv)
    m_u, m_v = xu.shape[0], xv.shape[0]
    u = np.broadcast_to(xu[:, None, :, None], (m_u, m_v, nu, nv)).ravel()
    v = np.broadcast_to(xv[None, :, None, :], (m_u, m_v, nu, nv)).ravel()
    weight = (wu[:, None, :, None] * wv[None, :, None, :]).ravel()
    ctrl, R, dR, ddR = surface.basis(u, v, nders=2)
    return ctrl, R, dR, ddR, weight, np.stack([u, v], axis=1)


def _element_of(surface, uv):
    """Index eu * n_el_v + ev of the non-empty knot span rectangle containing each point."""
    index = []
    for d in range(2):
        breaks = np.unique(surface.knots[d])
        index.append(np.clip(np.searchsorted(breaks, uv[:, d], side="right") - 1, 0, len(breaks) - 2))
    return index[0] * (len(np.unique(surface.knots[1])) - 1) + index[1]


def gauss_quadrature(surface, n_gauss=None):
    """Gauss rule with n_gauss points per direction (default p + 1) on every non-empty knot span."""
    n_gauss = _pair(n_gauss, surface)
    ctrl, R, dR, ddR, weight, uv = _tabulate(
        surface, np.unique(surface.knots[0]), np.unique(surface.knots[1]), n_gauss)
    return SurfaceQuadrature(ctrl, R, dR, ddR, weight, uv, _element_of(surface, uv))


def sub_quadrature(surface, u_range, v_range, n_gauss=None):
    """Gauss rule over the parametric rectangle u_range x v_range, split at the knots so the integrand is smooth
    on every piece."""
    n_gauss = _pair(n_gauss, surface)
    breaks = []
    for name, (lo, hi), knots in (("u_range", u_range, surface.knots[0]), ("v_range", v_range, surface.knots[1])):
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(f"{name} must satisfy 0 <= lo < hi <= 1, got {(lo, hi)}")
        inner = np.unique(knots)
        breaks.append(np.unique(np.concatenate([[lo, hi], inner[(inner > lo) & (inner < hi)]])))
    ctrl, R, dR, ddR, weight, uv = _tabulate(surface, breaks[0], breaks[1], n_gauss)
    return SurfaceQuadrature(ctrl, R, dR, ddR, weight, uv, _element_of(surface, uv))
