"""Assembly of the internal energy W_int (eq. 15), the internal forces q_int (eq. 34) and the consistent stiffness
K_int (A.1) from the pointwise integrands, with the sparsity pattern and scatter maps computed once.

Local vectors are r_loc = B^T grad_s and K_loc = B^T hess_s B with B the basis operator (s = B x_loc); the volume
penalty (eq. 24) couples every dof through p'' dv dv^T, which is kept as a rank-one factor beside the sparse matrix.
All reference-only data (the basis operator per element, the integrands' PointConstants, the CSR pattern and the
scatter maps) are built once in the constructor. The points are grouped by element, so that the state, the local
vectors and K_loc are batched matrix products per element. K_loc is symmetric: only its component pairs k <= l
(energies.COMPONENT_PAIRS) are computed from the packed Hessian, and the pairs l > k are scattered from them.
"""
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from shell_iga.constitutive import volume_penalty_energy
from shell_iga.energies import (COMPONENT_PAIRS, LocalState, constants_of_points, link_stretch_ratio_local,
                                local_terms, point_constants, point_major, volume_gradient)
from shell_iga.kinematics import X, basis_operator, reference_geometry

TERMS = ("membrane", "area", "bending", "volume")
_LOCAL = ("membrane", "area", "bending")

CHUNK_POINTS = 4096
"""Points per block of whole elements in residual_and_tangent. The packed Hessians and K_loc of all points at once
are arrays of 40 to 100 MB on a 40 x 40 net, which the allocator maps afresh (zero-filled pages) at every call.
Measured there (p = 3, 1369 elements, one tangent and one residual, CPU seconds user + system): one block 0.100 +
0.124, blocks of 16384 points 0.118 + 0.067, 4096 0.121 + 0.002, 1024 0.139 + 0.002, 256 0.182 + 0.002. The
blocks are of equal size (+-1 element): a 24 x 24 net's are 221 + 220 elements, not 256 + 185."""

THREADS_ENV = "SHELL_IGA_THREADS"
"""Environment variable: ShellEnergy.threads' default (docs/shell_cost.md "Two threads")."""


def default_threads():
    """SHELL_IGA_THREADS if set, else 2 on a machine of 2 or more cores, else 1 (the machine's, not the process's
    affinity: mpirun binds rank 0 to one core, and the worker leaves it, any_core)."""
    value = os.environ.get(THREADS_ENV)
    if value is None:
        return 2 if (os.cpu_count() or 1) >= 2 else 1
    if not value.strip().isdigit() or int(value) < 1:
        raise ValueError(f"{THREADS_ENV}: expected a positive integer, got {value!r}")
    return int(value)


_WORKER = []  # the one worker thread of the pipeline, started at the first threaded assembly


def any_core():
    """Let the calling thread (and what it starts) run on any core. mpirun binds each rank to one core (Open MPI's
    default at 2 ranks), and threads and children inherit it: the shell's worker then shared rank 0's core while
    rank 1 slept in the shell's wait (the coupled default's shell_s 7.6-7.8 s on one thread, 7.2-7.4 s unbound on
    two, idle), and so did the mesh built ahead (coupling.fields.ahead)."""
    try:
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (AttributeError, OSError):  # no affinity on this platform, or no core of those ours: keep the set
        pass


def _worker():
    """The process's one worker thread: the pipeline runs the element products of the next block on it while the
    calling thread scatters the last one, so one is all it uses."""
    if not _WORKER:
        _WORKER.append(ThreadPoolExecutor(1, thread_name_prefix="shell_iga", initializer=any_core))
    return _WORKER[0]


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

    weighted = ()  # K's own entries carry no weights (Reduction's do)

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

    def matrix(self, K_el, reduction=None):
        """K (A.1) from the element matrices, or T^T K T of a Reduction (its entries scattered once, straight into
        the reduced pattern)."""
        target = self if reduction is None else reduction
        size = target.nnz + 1
        values, mirror = K_el.ravel(), K_el[:, :, self.off_diagonal].ravel()
        data = np.bincount(target.csr_map, weights=values, minlength=size)
        data += np.bincount(target.csr_map_mirror, weights=mirror, minlength=size)
        for (entries, positions, excess), v in zip(target.weighted, (values, mirror)):
            data += np.bincount(positions, weights=v[entries] * excess, minlength=size)
        n = len(target.indptr) - 1
        return sp.csr_matrix((data[:target.nnz], target.indices, target.indptr), shape=(n, n))


class Reduction:
    """The element matrices' entries mapped straight into T^T K T for a reduction u = T a whose rows hold at most
    one entry (ShellModel's symmetry and rigid-bead reductions): an entry of rows/columns (i, j) lands in the
    reduced entry (col(i), col(j)) times T_i T_j, or in a discarded slot nnz where a held dof drops it. One scatter
    instead of K's and then T^T K T's: 12 + 7 ms -> 11 ms of a 40 x 40 tangent (CPU)."""

    def __init__(self, scatter, T):
        T = sp.csr_matrix(T)
        if T.shape[0] != scatter.n_dof:
            raise ValueError(f"T must have {scatter.n_dof} rows, got shape {T.shape}")
        if np.any(np.diff(T.indptr) > 1):
            raise ValueError("T must have at most one entry per row")
        self.T_t = T.T.tocsr()
        moved = np.flatnonzero(np.diff(T.indptr))
        column = np.full(scatter.n_dof, -1, dtype=np.int64)
        factor = np.zeros(scatter.n_dof)
        column[moved], factor[moved] = T.indices, T.data
        # the full pattern's entries (row, col) -> reduced ones, then the element entries through csr_map
        full_rows = np.repeat(np.arange(scatter.n_dof), np.diff(scatter.indptr))
        rows, cols = column[full_rows], column[scatter.indices]
        kept = (rows >= 0) & (cols >= 0)
        n_red = T.shape[1]
        unique, inverse = np.unique(rows[kept] * n_red + cols[kept], return_inverse=True)
        self.nnz = len(unique)
        self.indices = (unique % n_red).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(unique // n_red, minlength=n_red))])
        position = np.full(scatter.nnz, self.nnz)  # the dropped entries' slot
        position[kept] = inverse
        weight = factor[full_rows] * factor[scatter.indices]
        self.csr_map, self.csr_map_mirror = position[scatter.csr_map], position[scatter.csr_map_mirror]
        # The weights are 1 but on the pole ring's affine columns (1.4 % of a 40 x 40 net's entries): the entries
        # are scattered as they are, and those few again times (T_i T_j - 1) (the product of all: +3 ms a tangent).
        weighted = np.flatnonzero(kept & (weight != 1.0))
        self.weighted = tuple(
            (entries, position[full][entries], weight[full][entries] - 1.0)
            for full in (scatter.csr_map, scatter.csr_map_mirror)
            for entries in [np.flatnonzero(np.isin(full, weighted))])


class ShellEnergy:
    """W_int of the chosen terms on one patch, with q_int = dW/dx (eq. 34) and K_int (A.1) for control nets x.

    copies: how many copies of the patch make the full cell (8 for the octant). k_v is set by the full-cell volume
    copies * V and W_v = k_v (v - V)^2 / (2 V) with the patch's own v and V, so the patch energy is 1/copies of the
    full cell's. threads: 1, or 2 (any value above 1) to compute the tangent's element matrices on a second thread
    while this one computes the next block's integrands (default_threads(); the attribute may be set later); the
    calling thread scatters all blocks in one order, so the results do not depend on it, bit for bit. Attributes:
    reference (ReferenceGeometry at the points sorted by element), reference_volume V, k_v.
    """

    def __init__(self, quad, X_ctrl, params, terms=TERMS, copies=1, threads=None):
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
        n_blocks = -(-sc.n_el // max(1, CHUNK_POINTS // sc.n_qe))
        bounds = [k * sc.n_el // n_blocks for k in range(n_blocks + 1)]  # sorted by element: a block is a slice
        self._chunks = [(slice(e0, e1), slice(e0 * sc.n_qe, e1 * sc.n_qe)) for e0, e1 in zip(bounds, bounds[1:])]
        self._chunk_constants = [constants_of_points(self._constants, points) for _, points in self._chunks]
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ValueError(f"threads must be a positive integer, got {threads}")
        self.threads = default_threads() if threads is None else int(threads)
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
        # point-major by point_major's blocked copy: 0.07 ms against the reshape of the moved axes' 0.75 ms (4096
        # points), 4 ms of a 40 x 40 residual
        g = point_major(grads).reshape(len(Bw), sc.n_qe * 6, -1)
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

    def reduction(self, T):
        """The Reduction of residual_and_tangent's tangent to T^T K T for u = T a (at most one entry per row)."""
        return Reduction(self._scatter, T)

    def residual_and_tangent(self, x_ctrl, with_tangent=True, with_residual=True, reduction=None):
        """q_int (eq. 34), shape (3 n_ctrl,) (None unless with_residual), and K_int (A.1) as a Tangent (None
        unless with_tangent), assembled in blocks of whole elements (CHUNK_POINTS); with a Reduction, the Tangent
        of T^T K_int T (sparse part and rank-one vectors reduced)."""
        if not (with_tangent or with_residual):
            raise ValueError("residual_and_tangent: nothing asked (with_tangent and with_residual both False)")
        st = self._local_state(x_ctrl)
        has_volume = "volume" in self.terms
        p, dp = self._volume_penalty(st)[1:] if has_volume else (0.0, 0.0)
        sc = self._scatter
        # grad where the residual is asked and, for the tangent's rank-one part dp dv dv^T, dv/dx: the gradient of
        # x . (g_1 x g_2) / 3; apart, so that q_int is the same product whichever call computed it
        r_el = np.empty((sc.n_el, sc.n_loc, 3)) if with_residual else None
        rank_one = has_volume and with_tangent
        v_el = np.empty((sc.n_el, sc.n_loc, 3)) if rank_one else None
        K_el = np.empty((sc.n_el, sc.n_loc, len(COMPONENT_PAIRS), sc.n_loc)) if with_tangent else None
        # Two threads: the element products of a block (_element_matrix, two batched BLAS calls that hold the GIL
        # once each) on the worker while this thread computes the next block's integrands. The integrands are
        # numpy passes of a few microseconds each on a block: on two threads they contend for the GIL at every pass
        # (24 x 24: 15.7 -> 32.8 ms CPU, wall 26 -> 50 ms, docs/shell_cost.md "Two threads").
        worker = _worker() if with_tangent and self.threads > 1 and len(self._chunks) > 1 else None
        errors, products = np.geterr(), []  # numpy's error state is per thread: the worker takes the caller's
        for (elements, points), const in zip(self._chunks, self._chunk_constants):
            part = st.points(points)
            # the local terms plus the pointwise part p/3 x . (g_1 x g_2) of the volume term (eq. 25)
            _, grad, packed = local_terms(part, const, self.params, self._local, 2 if with_tangent else 1, p / 3.0)
            if with_residual:
                r_el[elements] = self._element_vectors(grad, elements)
            if rank_one:
                v_el[elements] = self._element_vectors(volume_gradient(part), elements)
            if worker is not None:
                products.append(worker.submit(_in_errstate(errors, self._element_matrix), packed, elements,
                                              K_el[elements]))
            elif with_tangent:
                self._element_matrix(packed, elements, out=K_el[elements])
        for product in products:  # every block's rows written before the scatter; raises what a product raised
            product.result()
        q_int = sc.vector(r_el) if with_residual else None
        if not with_tangent:
            return q_int, None
        rank_one = ((dp, sc.vector(v_el)),) if rank_one else ()
        if reduction is not None:
            rank_one = tuple((coef, reduction.T_t @ vector) for coef, vector in rank_one)
        return q_int, Tangent(sc.matrix(K_el, reduction), rank_one)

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


def _in_errstate(errors, function):
    def call(*args):
        with np.errstate(**errors):
            return function(*args)
    return call


def _reordered(ref, order):
    return type(ref)(*(getattr(ref, f)[order] for f in ref.__dataclass_fields__))
