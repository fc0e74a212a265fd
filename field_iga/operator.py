"""Eq. (39)'s matrix at the cost of the solution's elements, with everything the membrane's shape does not change kept
for the run.

`FieldOperator(discretisation)` holds what depends only on the spaces and the map's (u, v) NURBS basis: Gauss points
and weights per solution element, the univariate tables, the element unknowns, the rational basis of the layer
surfaces at the points, the hats in w, the face tables of the membrane and electrode terms, the CSR pattern of the
whole system and the scatter index of every element block into it; field_iga.potential.solve_potential takes it from
`operator_for` (built on first use per discretisation structure, then kept), so that a solve on a new
membrane then computes only the layer surfaces, the geometric factors and the values.

Quadrature: one tensor Gauss rule per solution element (knot span triple), p + 2 points per direction, split into
sub-cells only at the map's knots across which the map is C^k with k < p - 1 (QuadratureRule.split_below).
Measured on the exact sphere along the field study's IGA paths (docs/field_iga_cost.md), unsplit elements against
the split rule: p = 2 across C1 knots (a p = 2 shell) and p = 3 across C2 knots (a p = 3 shell) kept every rate
within 0.1; p = 3 across C1 knots cut the jump's rate 3.12 -> 2.05, p = 4 across C2 knots 3.99 -> 3.27. The
coupled scene (p = 3 field, p = 3 shell) is not split: its 8 x 8 x 3 + 9 x 8 x 8 elements, where the former cells
were 10.5x as many, and the resting cell's half-cell force moved by 3.4e-6 of itself.

Stiffness by sum factorisation (Bressan and Takacs 2019, per element): K_e = sum_ij sum_q B_i(a) G_ij(q) B_j(b)
contracted one direction at a time, w, then v, then u, as batched matrix products; no trivariate basis is formed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from field_iga.assembly import inverse_3x3
from field_iga.patches import DegenerateParametrisation
from shell_iga.quadrature import gauss_rule

CHUNK_CELLS = 1024  # element matrices (c, 64, 64) at p = 3 built at once: 34 MB per chunk


SPLIT_ALL = 1 << 30  # split_below: every knot of the map, as the former rule


@dataclass(frozen=True)
class QuadratureRule:
    """Gauss points per direction and sub-cell (None: p + 2), and where an element is split into sub-cells: at the
    map's knots across which the map is only C^k, k < split_below (None: p - 1, p the field's degree; the layers
    are C0). An element's sub-cells are its quadrature points' tensor grid, padded with weightless points, so the
    assembly stays per element."""

    points: int | None = None
    split_below: int | None = None

    def n_points(self, degree: int) -> int:
        return int(self.points or degree + 2)


DEFAULT_RULE = QuadratureRule()


def _direction(space, breaks, n_g, group=False):
    """Points, weights (n, g), span (n,) and tables (n, 2, p + 1, g) (value, derivative) of one direction, per
    interval of breaks, or with group per knot span of the space (its intervals' points together, padded with
    weight 0 to the longest): every point of an interval sees the same p + 1 functions."""
    x, w = gauss_rule(breaks, n_g)
    if group:
        span = space.basis(x[:, 0], 0)[0]
        spans, first, count = np.unique(span, return_index=True, return_counts=True)
        g = int(count.max()) * n_g
        row = np.searchsorted(spans, span)
        slot = np.arange(len(span)) - first[row]  # the interval's place in its span
        gx = np.repeat(x[first], count.max(), axis=1)  # padding: the span's first points, weight 0
        gw = np.zeros((len(spans), g))
        cols = slot[:, None] * n_g + np.arange(n_g)
        gx[row[:, None], cols], gw[row[:, None], cols] = x, w
        x, w = gx, gw
    span, ders = space.basis(x.ravel(), 1)
    tables = ders.reshape(x.shape + ders.shape[1:]).transpose(0, 2, 3, 1)
    return x, w, span.reshape(x.shape)[:, 0], np.ascontiguousarray(tables)


def _in_range(breaks, lo, hi):
    return breaks[(breaks >= lo - 1e-14) & (breaks <= hi + 1e-14)]


def _tensor_dofs(ps, spans, cells):
    """Global unknowns (c, n_loc) of the cells (index triples into the per-direction spans)."""
    index = [s[c][:, None] - space.degree + np.arange(space.degree + 1) for s, c, space in zip(spans, cells, ps.spaces)]
    n_c = len(cells[0])
    return ps.dofs[index[0][:, :, None, None], index[1][:, None, :, None], index[2][:, None, None, :]].reshape(n_c, -1)


class _MapBasis:
    """The map's rational (u, v) basis at the points (u, v) and the hats at w: X and J on any layers of the patch."""

    def __init__(self, patch, u, v, w):
        self.ctrl, R, dR, _ = patch.surface.basis(u, v, nders=1)
        self.RdR = np.concatenate([R[:, :, None], dR], axis=2)  # (n, a, 3): R, R_u, R_v
        self.L, self.dL = patch.hats(w)  # (k, n_w)

    def surfaces(self, patch):
        """S, S_u, S_v of every layer at the (u, v) points: (k, 3, n, 3)."""
        k = len(patch.layers)
        P = patch.layers.reshape(k, -1, 3)[:, self.ctrl]  # (k, n, a, 3)
        n, a = self.ctrl.shape
        S = self.RdR.transpose(0, 2, 1) @ P.transpose(1, 2, 0, 3).reshape(n, a, 3 * k)  # (n, 3, k 3)
        return S.reshape(n, 3, k, 3).transpose(2, 1, 0, 3)

    def pointwise(self, patch):
        """X (n, 3) and J (n, 3, 3) when the (u, v) and w points pair up one to one (faces)."""
        S = self.surfaces(patch)
        X = np.einsum("kn,kni->ni", self.L, S[:, 0])
        J = np.stack([np.einsum("kn,kni->ni", self.L, S[:, 1]), np.einsum("kn,kni->ni", self.L, S[:, 2]),
                      np.einsum("kn,kni->ni", self.dL, S[:, 0])], axis=-1)
        return X, J


class VolumeOperator:
    """One patch's element tables and the geometric factor G = w det J J^-1 J^-T of a membrane (eq. 39's
    sigma* grad Phi . grad dPhi, its coefficient applied to the summed values)."""

    def __init__(self, ps, rule: QuadratureRule):
        n_g = rule.n_points(max(ps.degree))
        self.directions = [_direction(s, b, n_g, group=True) for s, b in zip(ps.spaces, _breaks(ps, rule))]
        (xu, wu, su, _), (xv, wv, sv, _), (xw, ww, sw, _) = self.directions
        self.shape = (len(su), len(sv), len(sw))
        self.cells = tuple(a.ravel() for a in np.meshgrid(*map(np.arange, self.shape), indexing="ij"))
        self.dofs = _tensor_dofs(ps, (su, sv, sw), self.cells)
        self.g = (xu.shape[1], xv.shape[1], xw.shape[1])
        # the points form a tensor grid per patch: the (u, v) basis once per (u, v) point, the hats once per w
        uu, vv = np.meshgrid(xu.ravel(), xv.ravel(), indexing="ij")
        self.map_basis = _MapBasis(ps.patch, uu.ravel(), vv.ravel(), xw.ravel())
        self.weight = (wu[:, None, None, :, None, None] * wv[None, :, None, None, :, None]
                       * ww[None, None, :, None, None, :]).reshape((-1,) + self.g)  # (c, gu, gv, gw)
        self.grid = (xu, xv, xw)

    def _to_cells(self, a):
        """(n_u g, n_v g, n_w g, ...) point grid -> (c, gu, gv, gw, ...)."""
        (eu, ev, ew), (gu, gv, gw) = self.shape, self.g
        tail = a.shape[3:]
        a = a.reshape((eu, gu, ev, gv, ew, gw) + tail)
        a = a.transpose((0, 2, 4, 1, 3, 5) + tuple(range(6, 6 + len(tail))))
        return a.reshape((eu * ev * ew, gu, gv, gw) + tail)

    def _jacobian(self, patch):
        """The layer surfaces (k, 3, n_uv, 3) and J (n_u, n_v, n_w, 3, 3) on the point grid."""
        S = self.map_basis.surfaces(patch)
        L, dL = self.map_basis.L, self.map_basis.dL
        # J's columns S_u L, S_v L, S L' on the grid: (column, n_uv, i, k) @ (column, k, n_w)
        SL = S[:, [1, 2, 0]].transpose(1, 2, 3, 0) @ np.stack([L, L, dL])[:, None]  # (column, n_uv, i, n_w)
        return S, SL.transpose(1, 3, 2, 0).reshape(tuple(x.size for x in self.grid) + (3, 3))

    def volume(self, patch) -> float:
        """int 1 dOmega by this rule: the quadrature of det J."""
        return float((self.weight * self._to_cells(np.linalg.det(self._jacobian(patch)[1]))).sum())

    def geometric_factor(self, patch, stats=None):
        """G (c, 3, 3, gu, gv, gw) on this patch's layers; det J <= 0 anywhere is refused (a degenerate map)."""
        S, J = self._jacobian(patch)
        L = self.map_basis.L
        n_u, n_v, n_w = J.shape[:3]
        det, Jinv = inverse_3x3(J)
        if det.min() <= 0.0:
            i = np.unravel_index(np.argmin(det), det.shape)
            X = np.einsum("kni,kw->nwi", S[:, 0], L).reshape(n_u, n_v, n_w, 3)[i]
            uvw = [float(x.ravel()[k]) for x, k in zip(self.grid, i)]
            raise DegenerateParametrisation(
                f"{patch.name} patch: det J = {det[i]:.3g} <= 0 at (u, v, w) = {np.round(uvw, 4).tolist()},"
                f" x = {np.round(X, 4).tolist()} um: the membrane is not star-shaped enough for this map")
        if stats is not None:
            # scaled Jacobian det J / (|X_u| |X_v| |X_w|): 1 for orthogonal directions, -> 0 for flat cells
            stats[f"det_J_min_{patch.name}"] = float(det.min())
            stats[f"det_J_ratio_{patch.name}"] = float(det.min() / det.max())
            stats[f"scaled_jacobian_min_{patch.name}"] = float(
                (det / np.prod(np.linalg.norm(J, axis=-2), axis=-1)).min())
        G = det[..., None, None] * (Jinv @ Jinv.swapaxes(-1, -2))
        G = self._to_cells(G) * self.weight[..., None, None]  # (c, gu, gv, gw, 3, 3)
        return np.ascontiguousarray(G.transpose(0, 4, 5, 1, 2, 3))

    def stiffness(self, G, cells):
        """K_e (c, n_loc, n_loc) of int grad N_a . grad N_b dOmega by sum factorisation over the cells (a slice)."""
        tables = [d[3][c[cells]] for d, c in zip(self.directions, self.cells)]  # (c, 2, p + 1, g)
        return sum_factorised(G[cells], *tables)


def sum_factorised(G, Bu, Bv, Bw):
    """K[c, (a1 a2 a3), (b1 b2 b3)] = sum_ij sum_q D_i N_a(q) G_ij(q) D_j N_b(q), N_a = B_a1(u) B_a2(v) B_a3(w):
    contracted over w, then v, then u. G (c, 3, 3, gu, gv, gw) symmetric in ij, B (c, 2, p + 1, g) (value,
    derivative). Per element and (i, j) that is gu gv p^2 gw + gu p^4 gv + p^6 gu products instead of the
    p^6 gu gv gw of the per-point outer products. The terms stay in the contraction's layout (a3 b3 a2 b2 a1 b1)
    and are transposed once at the end (each 7-index transpose of the block array cost as much as a contraction)."""
    n_c, _, _, gu, gv, gw = G.shape
    pa, pb, pc = Bu.shape[2], Bv.shape[2], Bw.shape[2]
    shape = (n_c, pc, pc, pb, pb, pa, pa)
    diagonal, upper = np.zeros(shape), np.zeros(shape)

    def pair(B, i, j, d):  # (c, g, p^2): D_i B_a D_j B_b at each point of direction d
        o = (int(i == d), int(j == d))
        return (B[:, o[0], :, None, :] * B[:, o[1], None, :, :]).reshape(n_c, -1, B.shape[-1]).transpose(0, 2, 1)

    for i in range(3):
        for j in range(i, 3):
            T = G[:, i, j].reshape(n_c, gu * gv, gw) @ pair(Bw, i, j, 2)  # (c, gu gv, pc^2)
            T = T.reshape(n_c, gu, gv, pc * pc).transpose(0, 1, 3, 2).reshape(n_c, gu * pc * pc, gv)
            T = T @ pair(Bv, i, j, 1)  # (c, gu pc^2, pb^2)
            T = T.reshape(n_c, gu, pc * pc * pb * pb).transpose(0, 2, 1) @ pair(Bu, i, j, 0)  # (c, pc^2 pb^2, pa^2)
            (diagonal if i == j else upper)[...] += T.reshape(shape)
    # G_ji = G_ij: the (j, i) terms are the (i, j) ones with test and trial swapped
    K = diagonal + upper + upper.transpose(0, 2, 1, 4, 3, 6, 5)
    n_loc = pa * pb * pc
    return K.transpose(0, 5, 3, 1, 6, 4, 2).reshape(n_c, n_loc, n_loc)


class FaceOperator:
    """Cells of one patch face (fixed = {direction: value}) on the given breakpoints of its two free directions:
    basis values (c, g^2, n_loc) and unknowns kept; area elements and points from each membrane's layers."""

    def __init__(self, ps, fixed: dict, breaks: dict, n_g: int):
        direction = next(iter(fixed))
        self.free = [d for d in range(3) if d != direction]
        rules = []
        for d, space in enumerate(ps.spaces):
            if d == direction:
                span, ders = space.basis(np.array([float(fixed[d])]), 1)
                rules.append((np.array([[float(fixed[d])]]), np.ones((1, 1)), span,
                              ders.reshape((1, 1) + ders.shape[1:]).transpose(0, 2, 3, 1)))
            else:
                rules.append(_direction(space, breaks[d], n_g))
        shape = tuple(len(r[2]) for r in rules)
        self.cells = tuple(a.ravel() for a in np.meshgrid(*map(np.arange, shape), indexing="ij"))
        self.dofs = _tensor_dofs(ps, tuple(r[2] for r in rules), self.cells)
        n_c = len(self.cells[0])
        V = [r[3][c][:, 0] for r, c in zip(rules, self.cells)]  # values (c, p + 1, g_d)
        N = np.einsum("caq,cbr,cds->cqrsabd", *V)
        self.n_points = N.shape[1] * N.shape[2] * N.shape[3]
        self.N = N.reshape(n_c, self.n_points, -1)
        x = [r[0][c] for r, c in zip(rules, self.cells)]
        w = [r[1][c] for r, c in zip(rules, self.cells)]
        self.uvw = np.stack(np.broadcast_arrays(x[0][:, :, None, None], x[1][:, None, :, None],
                                                x[2][:, None, None, :]), axis=-1).reshape(n_c, self.n_points, 3)
        self.weight = (w[0][:, :, None, None] * w[1][:, None, :, None] * w[2][:, None, None, :]).reshape(n_c, -1)
        u, v, ww = (self.uvw[..., d].ravel() for d in range(3))
        self.map_basis = _MapBasis(ps.patch, u, v, ww)

    def measure(self, patch):
        """Points X (c, g^2, 3) and the area weights w |X_a x X_b| (c, g^2) on this patch's layers."""
        X, J = self.map_basis.pointwise(patch)
        a, b = self.free
        area = np.linalg.norm(np.cross(J[:, :, a], J[:, :, b]), axis=-1).reshape(self.weight.shape)
        return X.reshape(self.weight.shape + (3,)), self.weight * area

    def mass(self, patch):
        """int N_a N_b dS per cell (c, n_loc, n_loc)."""
        _, dS = self.measure(patch)
        return (self.N * dS[..., None]).transpose(0, 2, 1) @ self.N

    def load(self, patch, data):
        """int g N_a dS per cell (c, n_loc) for the data g(points (n, 3))."""
        X, dS = self.measure(patch)
        g = np.asarray(data(X.reshape(-1, 3))).reshape(dS.shape)
        return np.einsum("cga,cg->ca", self.N, dS * g)


class Pattern:
    """The CSR pattern of a set of element blocks (each a (c, n_loc) array of unknowns, square blocks) and the
    index of every block entry into the CSR data: a new matrix is one bincount per block set."""

    def __init__(self, blocks, n):
        keys = [(d[:, :, None].astype(np.int64) * n + d[:, None, :]).ravel() for d in blocks]
        unique, inverse = np.unique(np.concatenate(keys), return_inverse=True)
        rows, columns = np.divmod(unique, n)
        self.indptr = np.searchsorted(rows, np.arange(n + 1))
        self.indices = columns.astype(np.int32)
        self.n, self.nnz = n, len(unique)
        bounds = np.cumsum([0] + [k.size for k in keys])
        self.scatter = [inverse[a:b].reshape(d.shape[0], -1) for a, b, d in zip(bounds[:-1], bounds[1:], blocks)]

    def add(self, data, which, values, cells=slice(None)):
        """data += the block values (c, n_loc, n_loc) of block set `which` (cells: the slice they are of)."""
        data += np.bincount(self.scatter[which][cells].ravel(), values.ravel(), minlength=self.nnz)

    def matrix(self, data):
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def _breaks(ps, rule):
    """Per direction: the solution's breakpoints and the map's knots of continuity below rule.split_below."""
    surface = ps.patch.surface
    below = max(ps.degree) - 1 if rule.split_below is None else rule.split_below
    out = []
    for d, space in enumerate(ps.spaces):
        if d < 2:
            knots, counts = np.unique(surface.knots[d], return_counts=True)
            rough = knots[surface.degree[d] - counts < below]
        else:
            rough = ps.patch.w_layers if below > 0 else np.zeros(0)
        out.append(np.union1d(space.breaks, rough))
    return tuple(out)


def outer_ranges(frame, face):
    """The part of the fluid's w = 1 face that is one box face."""
    u1, v1 = frame.corner_uv
    return {"outer_x": {0: (0.0, u1)}, "outer_y": {0: (u1, 1.0), 1: (0.0, v1)},
            "top": {0: (u1, 1.0), 1: (v1, 1.0)}}[face]


class FieldOperator:
    """Everything of eq. (39)'s assembly that one run's membranes share (see the module doc); `pattern` is the CSR
    pattern of the whole system: interior and fluid elements, the membrane's cells (both sides) and the electrode."""

    def __init__(self, d, rule: QuadratureRule = DEFAULT_RULE):
        self.rule, self.n = rule, d.n_dof
        self.volumes = {"interior": VolumeOperator(d.interior, rule), "fluid": VolumeOperator(d.fluid, rule)}
        n_g = rule.n_points(max(d.interior.degree))
        inner, outer = d.interior, d.fluid
        both = {k: np.union1d(_breaks(inner, rule)[k], _breaks(outer, rule)[k]) for k in (0, 1)}
        # the membrane's cells: both sides' breakpoints, so that each side's basis is one polynomial on a cell
        self.membrane = (FaceOperator(inner, {2: 1.0}, both, n_g), FaceOperator(outer, {2: 0.0}, both, n_g))
        self.faces = {("interior", "sym_z"): FaceOperator(inner, {1: 0.0}, _breaks(inner, rule), n_g),
                      ("fluid", "sym_z"): FaceOperator(outer, {1: 0.0}, _breaks(outer, rule), n_g)}
        for face in ("top", "outer_x", "outer_y"):
            ranges = outer_ranges(d.patches.frame, face)
            breaks = {k: _in_range(_breaks(outer, rule)[k], *ranges.get(k, (0.0, 1.0))) for k in (0, 1)}
            self.faces[("fluid", face)] = FaceOperator(outer, {2: 1.0}, breaks, n_g)
        membrane_dofs = np.concatenate([self.membrane[1].dofs, self.membrane[0].dofs], axis=1)  # [[.]] = out - in
        self.pattern = Pattern([self.volumes["interior"].dofs, self.volumes["fluid"].dofs, membrane_dofs,
                                self.faces[("fluid", "top")].dofs], d.n_dof)
        self.linear = {}  # field_iga.potential's kept factorisations, one per free system
        self.traces = {}  # field_iga.traction's MembraneTrace per sampled parameter set

    def stiffness(self, name, patch, stats=None):
        """Real CSR data of int grad N_a . grad N_b dOmega over one patch (its coefficient applied by the caller)."""
        volume = self.volumes[name]
        G = volume.geometric_factor(patch, stats)
        data = np.zeros(self.pattern.nnz)
        which = 0 if name == "interior" else 1
        for start in range(0, len(volume.dofs), CHUNK_CELLS):
            cells = slice(start, start + CHUNK_CELLS)
            self.pattern.add(data, which, volume.stiffness(G, cells), cells)
        return data

    def membrane_term(self, d):
        """Real CSR data of int_gamma [[N_a]] [[N_b]] dgamma, [[Phi]] = Phi_out - Phi_in (eq. 39)."""
        inner, outer = self.membrane
        _, da = inner.measure(d.interior.patch)
        jump = np.concatenate([outer.N, -inner.N], axis=2)
        data = np.zeros(self.pattern.nnz)
        self.pattern.add(data, 2, (jump * da[..., None]).transpose(0, 2, 1) @ jump)
        return data

    def electrode(self, d):
        """Real CSR data of the electrode's int N_a N_b dS and its load int N_a dS (the fluid's top face)."""
        face = self.faces[("fluid", "top")]
        data = np.zeros(self.pattern.nnz)
        self.pattern.add(data, 3, face.mass(d.fluid.patch))
        load = face.load(d.fluid.patch, lambda x: np.ones(len(x)))
        return data, np.bincount(face.dofs.ravel(), load.ravel(), minlength=self.n)


_CACHE: dict = {}
CACHE_SIZE = 4  # operators of distinct discretisations kept (a study alternates a few resolutions)


def _signature(d, rule):
    parts = [rule, d.resolution, d.n_dof, tuple(d.patches.frame.corner_uv)]
    for ps in (d.interior, d.fluid):
        s = ps.patch.surface
        parts += [ps.patch.name, s.degree, *(k.tobytes() for k in s.knots), s.weights.tobytes(),
                  ps.patch.w_layers.tobytes(), *(sp_.knots.tobytes() for sp_ in ps.spaces), ps.dofs.tobytes()]
    return tuple(parts)


def operator_for(d, rule: QuadratureRule = DEFAULT_RULE) -> FieldOperator:
    """The FieldOperator of this discretisation's structure (spaces, numbering, the map's (u, v) basis), built on
    first use and kept: the membranes of one run share it, whatever their control points."""
    key = _signature(d, rule)
    if key not in _CACHE:
        while len(_CACHE) >= CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = FieldOperator(d, rule)
    return _CACHE[key]
