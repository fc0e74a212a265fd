"""Tensor Gauss rules over the cells of a patch (volume) or of one of its faces, tabulated in chunks of cells.

A cell is a box of the quadrature breakpoints (the solution's knots and the map's knots and layers together), so the
integrand is smooth inside it and every point of it sees the same p + 1 basis functions per direction.
"""
from dataclasses import dataclass

import numpy as np

from field_iga.space import PatchSpace
from shell_iga.quadrature import gauss_rule

CHUNK_POINTS = 40000  # points tabulated at once: bounds the memory of the (points x local functions) arrays


@dataclass
class CellBatch:
    """Quadrature data of n_cells cells with n_g points each."""

    dofs: np.ndarray  # (n_cells, n_loc)
    N: np.ndarray  # (n_cells, n_g, n_loc)
    dN: np.ndarray  # (n_cells, n_loc, n_g, 3) parametric (local function first: the layout the stiffness needs)
    X: np.ndarray  # (n_cells, n_g, 3)
    J: np.ndarray  # (n_cells, n_g, 3, 3) columns dX/du, dX/dv, dX/dw
    weight: np.ndarray  # (n_cells, n_g) parametric Gauss weight
    uvw: np.ndarray  # (n_cells, n_g, 3)
    element: np.ndarray  # (n_cells,) the solution element (knot span triple) the cell lies in


def _rules(ps: PatchSpace, n_gauss, fixed, ranges):
    rules = []
    for d in range(3):
        if d in fixed:
            rules.append((np.array([[fixed[d]]]), np.ones((1, 1))))
            continue
        b = ps.quadrature_breaks[d]
        lo, hi = ranges.get(d, (0.0, 1.0))
        b = b[(b >= lo - 1e-14) & (b <= hi + 1e-14)]
        rules.append(gauss_rule(b, n_gauss))
    return rules


def _univariate(space, x):
    """Span (n_int,) and values/derivatives (n_int, n_g, 2, p + 1) of a univariate basis at the points x (n_int, n_g):
    every point of an interval sees the same p + 1 functions."""
    span, ders = space.basis(x.ravel(), 1)
    return span.reshape(x.shape)[:, 0], ders.reshape(x.shape + ders.shape[1:])


def _layer_surfaces(patch, xu, xv):
    """Each layer surface and its u, v derivatives on the tensor grid of the u and v points: (n_iu, n_iv, k, 3, gu,
    gv, 3) with the middle 3 = [S, S_u, S_v]; the rational basis is evaluated once per (u, v) point."""
    uu, vv = np.meshgrid(xu.ravel(), xv.ravel(), indexing="ij")
    ctrl, R, dR, _ = patch.surface.basis(uu.ravel(), vv.ravel(), nders=1)
    P = patch.layers.reshape(len(patch.layers), -1, 3)[:, ctrl]  # (k, n, a, 3)
    RdR = np.concatenate([R[:, :, None], dR], axis=2)  # (n, a, 3)
    S = np.einsum("nad,knai->kdni", RdR, P)
    k = len(patch.layers)
    S = S.reshape(k, 3, xu.shape[0], xu.shape[1], xv.shape[0], xv.shape[1], 3)
    return S.transpose(2, 4, 0, 1, 3, 5, 6)


def cell_batches(ps: PatchSpace, n_gauss=None, fixed=None, ranges=None, breaks=None):
    """Yield CellBatch over all cells: fixed = {direction: value} gives a face; ranges = {direction: (lo, hi)} a part
    of it (lo, hi breakpoints); breaks = {direction: array} replaces the patch's quadrature breakpoints.

    Tensor structure: the univariate bases are evaluated once per direction and the layer surfaces once per (u, v)
    point; a chunk of cells then takes outer products of them.
    """
    n_gauss = n_gauss or max(ps.degree) + 1
    fixed, ranges = fixed or {}, ranges or {}
    if breaks:
        ps = PatchSpace(ps.patch, ps.spaces, ps.dofs,
                        tuple(breaks.get(d, ps.quadrature_breaks[d]) for d in range(3)))
    rules = _rules(ps, n_gauss, fixed, ranges)
    (xu, wu), (xv, wv), (xw, ww) = rules
    spans, ders = zip(*(_univariate(space, x) for space, (x, _) in zip(ps.spaces, rules)))
    surfaces = _layer_surfaces(ps.patch, xu, xv)
    L, dL = ps.patch.hats(xw.ravel())
    hats = np.stack([L, dL], axis=1).reshape(len(L), 2, xw.shape[0], xw.shape[1]).transpose(2, 0, 1, 3)
    shape = (xu.shape[0], xv.shape[0], xw.shape[0])
    g = (xu.shape[1], xv.shape[1], xw.shape[1])
    n_g = int(np.prod(g))
    n_cells = int(np.prod(shape))
    per_chunk = max(1, CHUNK_POINTS // n_g)
    local = [np.arange(s.degree + 1) - s.degree for s in ps.spaces]
    for start in range(0, n_cells, per_chunk):
        cu, cv, cw = np.unravel_index(np.arange(start, min(start + per_chunk, n_cells)), shape)
        n_c = len(cu)
        S = surfaces[cu, cv]  # (c, k, 3, gu, gv, 3)
        Lw = hats[cw]  # (c, k, 2, gw)
        X = np.einsum("ckuvi,ckw->cuvwi", S[:, :, 0], Lw[:, :, 0])
        J = np.stack([np.einsum("ckuvi,ckw->cuvwi", S[:, :, 1], Lw[:, :, 0]),
                      np.einsum("ckuvi,ckw->cuvwi", S[:, :, 2], Lw[:, :, 0]),
                      np.einsum("ckuvi,ckw->cuvwi", S[:, :, 0], Lw[:, :, 1])], axis=-1)
        Du, Dv, Dw = ders[0][cu], ders[1][cv], ders[2][cw]  # (c, g, 2, p + 1)
        # outer products by broadcasting, laid out (c, a, b, d, i, j, k): local function first, then the point
        pu_, pv_, pw_ = (D.transpose(0, 2, 3, 1) for D in (Du, Dv, Dw))  # (c, 2, p + 1, g)
        fu = lambda o: pu_[:, o, :, None, None, :, None, None]  # noqa: E731
        fv = lambda o: pv_[:, o, None, :, None, None, :, None]  # noqa: E731
        fw = lambda o: pw_[:, o, None, None, :, None, None, :]  # noqa: E731
        vu, vv, vw = fu(0), fv(0), fw(0)
        N = (vu * vv * vw).reshape(n_c, -1, n_g).transpose(0, 2, 1)
        dN = np.stack([(fu(1) * vv * vw).reshape(n_c, -1, n_g), (vu * fv(1) * vw).reshape(n_c, -1, n_g),
                       (vu * vv * fw(1)).reshape(n_c, -1, n_g)], axis=-1)
        iu = spans[0][cu][:, None] + local[0]
        iv = spans[1][cv][:, None] + local[1]
        iw = spans[2][cw][:, None] + local[2]
        dofs = ps.dofs[iu[:, :, None, None], iv[:, None, :, None], iw[:, None, None, :]].reshape(n_c, -1)
        weight = (wu[cu][:, :, None, None] * wv[cv][:, None, :, None] * ww[cw][:, None, None, :]).reshape(n_c, n_g)
        uvw = np.stack(np.broadcast_arrays(xu[cu][:, :, None, None], xv[cv][:, None, :, None],
                                           xw[cw][:, None, None, :]), axis=-1).reshape(n_c, n_g, 3)
        element = np.ravel_multi_index((spans[0][cu], spans[1][cv], spans[2][cw]), [sp.n for sp in ps.spaces])
        yield CellBatch(dofs, N, dN, X.reshape(n_c, n_g, 3), J.reshape(n_c, n_g, 3, 3), weight, uvw, element)


def face_area(batch: CellBatch, fixed_direction: int) -> np.ndarray:
    """|dX/da x dX/db| over the two free directions of a face, (n_cells, n_g)."""
    a, b = [d for d in range(3) if d != fixed_direction]
    return np.linalg.norm(np.cross(batch.J[..., a], batch.J[..., b]), axis=-1)


def membrane_batches(discretisation, n_gauss=None):
    """The membrane gamma seen from both sides, cell by cell: (interior batch on its face w = 1, fluid batch on its
    face w = 0 at the same (u, v) points, dgamma), on the union of both sides' breakpoints (eq. 39's jump term)."""
    inner, outer = discretisation.interior, discretisation.fluid
    breaks = {d: np.union1d(inner.quadrature_breaks[d], outer.quadrature_breaks[d]) for d in (0, 1)}
    for b_in, b_out in zip(cell_batches(inner, n_gauss, {2: 1.0}, breaks=breaks),
                           cell_batches(outer, n_gauss, {2: 0.0}, breaks=breaks)):
        yield b_in, b_out, b_in.weight * face_area(b_in, 2)
