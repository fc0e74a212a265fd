"""Assembly of the internal energy W_int (eq. 15), the internal forces q_int (eq. 34) and the consistent stiffness
K_int (A.1) from the pointwise integrands, with the sparsity pattern and scatter maps computed once.

Local vectors are r_loc = B^T grad_s and K_loc = B^T hess_s B with B the basis operator (s = B x_loc); the volume
penalty (eq. 24) couples every dof through p'' dv dv^T, which is kept as a rank-one factor beside the sparse matrix.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from shell_iga.constitutive import volume_penalty_energy
from shell_iga.energies import area_point, bending_point, link_stretch_ratio, membrane_point, volume_point
from shell_iga.kinematics import basis_operator, enclosed_volume, reference_geometry

TERMS = ("membrane", "area", "bending", "volume")
_LOCAL_POINTS = {"membrane": membrane_point, "area": area_point, "bending": bending_point}


@dataclass(frozen=True)
class Tangent:
    """K = sparse + sum_k coef_k vector_k vector_k^T."""

    sparse: sp.csr_matrix
    rank_one: tuple = ()

    def matvec(self, y):
        y = np.asarray(y, dtype=float)
        return self.sparse @ y + sum(coef * vector * (vector @ y) for coef, vector in self.rank_one)

    def toarray(self):
        return self.sparse.toarray() + sum(coef * np.outer(vector, vector) for coef, vector in self.rank_one)


class _ElementScatter:
    """Quadrature points grouped by element, the element dofs and the CSR pattern of K with its scatter map."""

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
        # K_el is produced in the layout (e, n, k, l, m): row dof (n, k), column dof (m, l).
        d3 = 3 * self.ctrl
        rows = d3[:, :, None, None, None] + np.arange(3)[None, None, :, None, None]
        cols = d3[:, None, None, None, :] + np.arange(3)[None, None, None, :, None]
        rows, cols = np.broadcast_arrays(rows, cols)
        keys = rows.ravel().astype(np.int64) * self.n_dof + cols.ravel()
        unique, self.csr_map = np.unique(keys, return_inverse=True)
        self.indices = (unique % self.n_dof).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(unique // self.n_dof, minlength=self.n_dof))])
        self.nnz = len(unique)

    def vector(self, r_el):
        return np.bincount(self.dofs.ravel(), weights=r_el.ravel(), minlength=self.n_dof)

    def matrix(self, K_el):
        data = np.bincount(self.csr_map, weights=K_el.ravel(), minlength=self.nnz)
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
        self.params = params
        self.n_ctrl = len(X_ctrl)
        self._scatter = _ElementScatter(quad, self.n_ctrl)
        order = self._scatter.order
        self.weight = quad.weight[order]
        self._B = basis_operator(quad)[order]
        self._ctrl = quad.ctrl[order]
        sc = self._scatter
        # (e, n, (q, a)): the weighted basis operator of each element, transposed once
        self._Bw_element = np.ascontiguousarray(np.swapaxes(
            (self._B * self.weight[:, None, None]).reshape(sc.n_el, sc.n_qe * 6, sc.n_loc), 1, 2))
        self.reference = _reordered(reference_geometry(quad, X_ctrl), order)
        self.reference_volume = enclosed_volume(self._state(X_ctrl), self.weight)
        self.k_v = params.k_v(copies * self.reference_volume) if "volume" in terms else 0.0

    def _state(self, x_ctrl):
        x_ctrl = np.asarray(x_ctrl, dtype=float)
        if x_ctrl.size != 3 * self.n_ctrl:
            raise ValueError(f"x_ctrl must hold {3 * self.n_ctrl} coordinates, got shape {x_ctrl.shape}")
        return np.matmul(self._B, x_ctrl.reshape(-1, 3)[self._ctrl])

    def _local_terms(self, s, with_hessian):
        """Pointwise energy, gradient and Hessian (None unless with_hessian) summed over the local terms."""
        energy, grad = np.zeros(len(s)), np.zeros(s.shape)
        hess = np.zeros(s.shape + s.shape[1:]) if with_hessian else None
        for term in self.terms:
            if term in _LOCAL_POINTS:
                e, g, _ = _LOCAL_POINTS[term](s, self.reference, self.params, with_hessian, out=hess)
                energy, grad = energy + e, grad + g
        return energy, grad, hess

    def _element_vector(self, grad):
        r_q = np.matmul(np.swapaxes(self._B, 1, 2), grad) * self.weight[:, None, None]
        sc = self._scatter
        return r_q.reshape(sc.n_el, sc.n_qe, sc.n_loc, 3).sum(axis=1)

    def _element_matrix(self, hess):
        """K_el[e, n, k, l, m] = sum_q w_q B[q, a, n] H[q, a, k, b, l] B[q, b, m]: one product per point over b,
        then one per element over (q, a), so no large array is transposed."""
        sc = self._scatter
        n_q = len(hess)
        HB = np.matmul(np.ascontiguousarray(hess.transpose(0, 1, 2, 4, 3)).reshape(n_q, 54, 6), self._B)
        HB = HB.reshape(sc.n_el, sc.n_qe * 6, 9 * sc.n_loc)
        return np.matmul(self._Bw_element, HB)

    def _volume(self, s, with_hessian=False):
        """(v, W_v, p, dp/dv, point gradient and Hessian of v's integrand) for the volume term."""
        e, grad, hess = volume_point(s, with_hessian)
        v = float(self.weight @ e)
        W, p, dp = volume_penalty_energy(v, self.reference_volume, self.k_v)
        return v, W, p, dp, grad, hess

    def energies(self, x_ctrl):
        """Energy of each chosen term [pN um]."""
        s = self._state(x_ctrl)
        out = {t: float(self.weight @ _LOCAL_POINTS[t](s, self.reference, self.params, False)[0])
               for t in self.terms if t in _LOCAL_POINTS}
        if "volume" in self.terms:
            out["volume"] = self._volume(s)[1]
        return out

    def energy(self, x_ctrl):
        """W_int (eq. 15) of the chosen terms [pN um]; +inf where a spectrin link reaches L_max."""
        return sum(self.energies(x_ctrl).values())

    def residual_and_tangent(self, x_ctrl, with_tangent=True):
        """q_int (eq. 34), shape (3 n_ctrl,), and K_int (A.1) as a Tangent (None unless with_tangent)."""
        s = self._state(x_ctrl)
        _, grad, hess = self._local_terms(s, with_tangent)
        rank_one = ()
        if "volume" in self.terms:
            _, _, p, dp, grad_v, hess_v = self._volume(s, with_tangent)
            dv = self._scatter.vector(self._element_vector(grad_v))
            grad = grad + p * grad_v
            if with_tangent:
                hess_v *= p
                hess += hess_v
            rank_one = ((dp, dv),)
        q_int = self._scatter.vector(self._element_vector(grad))
        if not with_tangent:
            return q_int, None
        return q_int, Tangent(self._scatter.matrix(self._element_matrix(hess)), rank_one)

    def residual(self, x_ctrl):
        """q_int = dW_int/dx (eq. 34), shape (3 n_ctrl,)."""
        return self.residual_and_tangent(x_ctrl, with_tangent=False)[0]

    def tangent(self, x_ctrl):
        """K_int = d q_int / dx (A.1) as a Tangent: sparse part plus the volume term's rank-one part."""
        return self.residual_and_tangent(x_ctrl)[1]

    def volume(self, x_ctrl):
        """Enclosed volume v of the patch (eq. 8)."""
        return enclosed_volume(self._state(x_ctrl), self.weight)

    def pressure(self, x_ctrl):
        """Inner pressure p = dW_v/dv (eq. 25) [Pa]; zero without the volume term."""
        if "volume" not in self.terms:
            return 0.0
        return self._volume(self._state(x_ctrl))[2]

    def max_stretch_ratio(self, x_ctrl):
        """max over points and links of lam L_0 / L_max; the membrane energy is finite only below 1 (16_2)."""
        return float(link_stretch_ratio(self._state(x_ctrl), self.reference, self.params).max())


def _reordered(ref, order):
    return type(ref)(*(getattr(ref, f)[order] for f in ref.__dataclass_fields__))
