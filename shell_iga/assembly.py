"""Assembly of the internal energy W_int (eq. 15), the internal forces q_int (eq. 34) and the consistent stiffness
K_int (A.1) from the pointwise integrands, with the sparsity pattern and scatter maps computed once.

Local vectors are r_loc = B^T grad_s and K_loc = B^T hess_s B with B the basis operator (s = B x_loc); the volume
penalty (eq. 24) couples every dof through p'' dv dv^T, which is kept as a rank-one factor beside the sparse matrix.
All reference-only data (the basis operator per element, the integrands' PointConstants, the CSR pattern and the
scatter maps) are built once in the constructor. The points are grouped by element, so that the state, the local
vectors and K_loc are batched matrix products per element. K_loc is symmetric: only its component pairs k <= l
(energies.COMPONENT_PAIRS) are computed from the packed Hessian, and the pairs l > k are scattered from them.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from shell_iga.constitutive import volume_penalty_energy
from shell_iga.energies import (COMPONENT_PAIRS, LocalState, constants_of_points, link_stretch_ratio_local,
                                local_terms, point_constants, volume_gradient)
from shell_iga.kinematics import X, basis_operator, reference_geometry

TERMS = ("membrane", "area", "bending", "volume")
_LOCAL = ("membrane", "area", "bending")

CHUNK_POINTS = 4096
"""Points per block of whole elements in residual_and_tangent. The packed Hessians and K_loc of all points at once
are arrays of 40 to 100 MB on a 40 x 40 net, which the allocator maps afresh (zero-filled pages) at every call.
Measured there (p = 3, 1369 elements, one tangent and one residual, CPU seconds user + system): one block 0.100 +
0.124, blocks of 16384 points 0.118 + 0.067, 4096 0.121 + 0.002, 1024 0.139 + 0.002, 256 0.182 + 0.002."""


@dataclass(frozen=True)
class Tangent:
    """K = sparse + sum_k coef_k vector_k vector_k^T. ordering: a permutation of the dofs (an array or a
    shell_iga.newton.BandOrdering) under which the sparse part is banded (ShellModel's: the control net row by row),
    for newton.TangentSolver's banded factorisations."""

    sparse: sp.csr_matrix
    rank_one: tuple = ()
    ordering: object = None

    def matvec(self, y):
        y = np.asarray(y, dtype=float)
        return self.sparse @ y + sum(coef * vector * (vector @ y) for coef, vector in self.rank_one)

    def toarray(self):
        return self.sparse.toarray() + sum(coef * np.outer(vector, vector) for coef, vector in self.rank_one)


class _ElementScatter:
    """Quadrature points grouped by element, the element dofs and the CSR pattern of K with its scatter maps."""

    def __init__(self, quad, n_ctrl):
        order = np.argsort(quad.element, kind="stable")
        counts = np.bincount(quad.element)
        counts = counts[counts > 0]
        if np.any(counts != counts[0]):
            raise ValueError(f"quad: every element needs the same number of points, got {sorted(set(counts))}")
        self.order = order
        self.n_el, self.n_qe = len(counts), int(counts[0])
        ctrl = quad.ctrl[order].reshape(self.n_el, self.n_qe, -1)
        if np.any(ctrl != ctrl[:, :1]):
            raise ValueError("quad: the points of one element must share their basis functions (quad.ctrl)")
        self.ctrl = ctrl[:, 0]
        self.n_loc = self.ctrl.shape[1]
        self.n_dof = 3 * n_ctrl
        self.dofs = (3 * self.ctrl[:, :, None] + np.arange(3)).reshape(self.n_el, -1)  # (e, n k)
        # K_el is produced as (e, n, c, m): entry (row dof (n, k_c), column dof (m, l_c)) for the component pairs
        # c = (k_c, l_c), k_c <= l_c; the pairs with k_c < l_c also give the mirror entry ((m, l_c), (n, k_c)).
        k, l = (np.array(p) for p in zip(*COMPONENT_PAIRS))
        self.off_diagonal = np.flatnonzero(k < l)
        d3 = 3 * self.ctrl
        rows = d3[:, :, None, None] + k[None, None, :, None]
        cols = d3[:, None, None, :] + l[None, None, :, None]
        rows, cols = (a.ravel().astype(np.int64) for a in np.broadcast_arrays(rows, cols))
        mirror = np.broadcast_to(np.isin(np.arange(len(k)), self.off_diagonal)[None, None, :, None],
                                 (self.n_el, self.n_loc, len(k), self.n_loc)).ravel()
        keys = np.concatenate([rows * self.n_dof + cols, cols[mirror] * self.n_dof + rows[mirror]])
        unique, inverse = np.unique(keys, return_inverse=True)
        self.csr_map, self.csr_map_mirror = inverse[:len(rows)], inverse[len(rows):]
        self.indices = (unique % self.n_dof).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(unique // self.n_dof, minlength=self.n_dof))])
        self.nnz = len(unique)

    def vector(self, r_el):
        return np.bincount(self.dofs.ravel(), weights=r_el.ravel(), minlength=self.n_dof)

    def matrix(self, K_el):
        data = np.bincount(self.csr_map, weights=K_el.ravel(), minlength=self.nnz)
        data += np.bincount(self.csr_map_mirror, weights=K_el[:, :, self.off_diagonal].ravel(), minlength=self.nnz)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_dof, self.n_dof))


class ShellEnergy:
    """W_int of the chosen terms on one patch, with q_int = dW/dx (eq. 34) and K_int (A.1) for control nets x.

    copies: how many copies of the patch make the full cell (8 for the octant). k_v is set by the full-cell volume
    copies * V and W_v = k_v (v - V)^2 / (2 V) with the patch's own v and V, so the patch energy is 1/copies of the
    full cell's. Attributes: reference (ReferenceGeometry at the points sorted by element), reference_volume V, k_v.
    """

    def __init__(self, quad, X_ctrl, params, terms=TERMS, copies=1):
        terms = tuple(terms)
        unknown = sorted(set(terms) - set(TERMS))
        if unknown:
            raise ValueError(f"terms: unknown {unknown}, expected a subset of {TERMS}")
        if int(copies) != copies or copies < 1:
            raise ValueError(f"copies must be a positive integer, got {copies}")
        X_ctrl = np.asarray(X_ctrl, dtype=float)
        if X_ctrl.size % 3 or X_ctrl.size // 3 <= quad.ctrl.max():
            raise ValueError(f"X_ctrl must hold 3 coordinates for each of the {quad.ctrl.max() + 1} or more control "
                             f"points, got shape {X_ctrl.shape}")
        X_ctrl = X_ctrl.reshape(-1, 3)
        self.terms = terms
        self._local = tuple(t for t in terms if t in _LOCAL)
        self.params = params
        self.n_ctrl = len(X_ctrl)
        self._scatter = sc = _ElementScatter(quad, self.n_ctrl)
        order = sc.order
        self.weight = quad.weight[order]
        self._B = np.ascontiguousarray(basis_operator(quad)[order])  # (n_q, 6, n_loc)
        # (e, (q, a), n): the basis operator of each element, and weighted and transposed, (e, n, (q, a))
        self._B_element = self._B.reshape(sc.n_el, sc.n_qe * 6, sc.n_loc)
        self._Bw_element = np.ascontiguousarray(np.swapaxes(
            (self._B * self.weight[:, None, None]).reshape(sc.n_el, sc.n_qe * 6, sc.n_loc), 1, 2))
        self.reference = _reordered(reference_geometry(quad, X_ctrl), order)
        self._constants = point_constants(self.reference)
        per_chunk = max(1, CHUNK_POINTS // sc.n_qe)  # the points are sorted by element: a block is a slice
        self._chunks = [(slice(e0, min(e0 + per_chunk, sc.n_el)),
                         slice(e0 * sc.n_qe, min(e0 + per_chunk, sc.n_el) * sc.n_qe))
                        for e0 in range(0, sc.n_el, per_chunk)]
        self._chunk_constants = [constants_of_points(self._constants, points) for _, points in self._chunks]
        self._cache = (None, None)
        self.reference_volume = self._volume_of(self._local_state(X_ctrl))
        self.k_v = params.k_v(copies * self.reference_volume) if "volume" in terms else 0.0

    def _state(self, x_ctrl):
        """s = B x_loc at the points sorted by element, (n_q, 6, 3)."""
        x_ctrl = np.asarray(x_ctrl, dtype=float)
        if x_ctrl.size != 3 * self.n_ctrl:
            raise ValueError(f"x_ctrl must hold {3 * self.n_ctrl} coordinates, got shape {x_ctrl.shape}")
        s = np.matmul(self._B_element, x_ctrl.reshape(-1, 3)[self._scatter.ctrl])
        return s.reshape(-1, 6, 3)

    def _local_state(self, x_ctrl):
        """LocalState of x_ctrl; the last one is kept, since energy, residual and feasibility are asked at the
        same x in turn (line search)."""
        x_ctrl = np.asarray(x_ctrl, dtype=float)
        key, st = self._cache
        if key is None or key.shape != x_ctrl.shape or not np.array_equal(key, x_ctrl):
            st = LocalState(self._state(x_ctrl))
            self._cache = (x_ctrl.copy(), st)
        return st

    def _volume_of(self, st):
        """v = 1/3 sum_q w_q x . (g_1 x g_2) (eq. 8)."""
        return float(self.weight @ st.triple_product(X)) / 3.0

    def _element_vectors(self, grads, elements=slice(None)):
        """r_el[e, n, :] = sum_(q, a) w_q B[q, a, n] grad[q, a, :] for gradients (6, 3 m, n_q) stacked by m, of the
        points of the elements (a slice)."""
        sc = self._scatter
        Bw = self._Bw_element[elements]
        g = np.moveaxis(grads, -1, 0).reshape(len(Bw), sc.n_qe * 6, -1)
        return np.matmul(Bw, g)

    def _element_matrix(self, packed, elements=slice(None), out=None):
        """K_el[e, n, c, m] = sum_q w_q B[q, a, n] H[q, a, c, b] B[q, b, m] for the component pairs c (packed
        Hessian) of the elements (a slice): one product per point over b, then one per element over (q, a)."""
        sc = self._scatter
        Bw = self._Bw_element[elements]
        n_el = len(Bw)
        HB = np.matmul(packed.reshape(len(packed), -1, 6), self._B_points(elements))  # (n_q, (a, c), m)
        HB = HB.reshape(n_el, sc.n_qe * 6, -1)
        out = np.empty((n_el, sc.n_loc, len(COMPONENT_PAIRS), sc.n_loc)) if out is None else out
        np.matmul(Bw, HB, out=out.reshape(n_el, sc.n_loc, -1))
        return out

    def _B_points(self, elements):
        sc = self._scatter
        return self._B_element[elements].reshape(-1, 6, sc.n_loc)

    def _volume_penalty(self, st):
        """(W_v, p, dp/dv) of the volume term (eqs. 24, 25)."""
        return volume_penalty_energy(self._volume_of(st), self.reference_volume, self.k_v)

    def energies(self, x_ctrl):
        """Energy of each chosen term [pN um]."""
        st = self._local_state(x_ctrl)
        energies, _, _ = local_terms(st, self._constants, self.params, self._local, 0)
        out = {t: float(self.weight @ e) for t, e in energies.items()}
        if "volume" in self.terms:
            out["volume"] = self._volume_penalty(st)[0]
        return out

    def energy(self, x_ctrl):
        """W_int (eq. 15) of the chosen terms [pN um]; +inf where a spectrin link reaches L_max."""
        return sum(self.energies(x_ctrl).values())

    def residual_and_tangent(self, x_ctrl, with_tangent=True):
        """q_int (eq. 34), shape (3 n_ctrl,), and K_int (A.1) as a Tangent (None unless with_tangent), assembled in
        blocks of whole elements (CHUNK_POINTS)."""
        st = self._local_state(x_ctrl)
        has_volume = "volume" in self.terms
        p, dp = self._volume_penalty(st)[1:] if has_volume else (0.0, 0.0)
        sc = self._scatter
        # dv/dx, for the rank-one part dp dv dv^T: the gradient of x . (g_1 x g_2) / 3, assembled beside grad
        r_el = np.empty((sc.n_el, sc.n_loc, 6 if has_volume else 3))
        K_el = np.empty((sc.n_el, sc.n_loc, len(COMPONENT_PAIRS), sc.n_loc)) if with_tangent else None
        for (elements, points), const in zip(self._chunks, self._chunk_constants):
            part = st.points(points)
            # the local terms plus the pointwise part p/3 x . (g_1 x g_2) of the volume term (eq. 25)
            _, grad, packed = local_terms(part, const, self.params, self._local, 2 if with_tangent else 1, p / 3.0)
            if has_volume:
                grad = np.concatenate([grad, volume_gradient(part)], axis=1)
            r_el[elements] = self._element_vectors(grad, elements)
            if with_tangent:
                self._element_matrix(packed, elements, out=K_el[elements])
        if has_volume:
            q_int, rank_one = sc.vector(r_el[..., :3]), ((dp, sc.vector(r_el[..., 3:])),)
        else:
            q_int, rank_one = sc.vector(r_el), ()
        if not with_tangent:
            return q_int, None
        return q_int, Tangent(sc.matrix(K_el), rank_one)

    def residual(self, x_ctrl):
        """q_int = dW_int/dx (eq. 34), shape (3 n_ctrl,)."""
        return self.residual_and_tangent(x_ctrl, with_tangent=False)[0]

    def tangent(self, x_ctrl):
        """K_int = d q_int / dx (A.1) as a Tangent: sparse part plus the volume term's rank-one part."""
        return self.residual_and_tangent(x_ctrl)[1]

    def volume(self, x_ctrl):
        """Enclosed volume v of the patch (eq. 8)."""
        return self._volume_of(self._local_state(x_ctrl))

    def pressure(self, x_ctrl):
        """Inner pressure p = dW_v/dv (eq. 25) [Pa]; zero without the volume term."""
        if "volume" not in self.terms:
            return 0.0
        return self._volume_penalty(self._local_state(x_ctrl))[1]

    def max_stretch_ratio(self, x_ctrl):
        """max over points and links of lam L_0 / L_max; the membrane energy is finite only below 1 (16_2)."""
        return float(link_stretch_ratio_local(self._local_state(x_ctrl), self._constants, self.params).max())


def _reordered(ref, order):
    return type(ref)(*(getattr(ref, f)[order] for f in ref.__dataclass_fields__))
