"""Matrices of eq. (39) on the patches: sigma* grad Phi . grad dPhi on each side, the membrane admittance term
Y [[Phi]] [[dPhi]] (the only coupling of the sides) and the electrode's Robin term Y_e Phi dPhi.

Element matrices are batched products over chunks of cells; the sparse matrix is summed from COO triplets once.
This is the former assembly (cells split at the map's knots, per-point trivariate products), kept as the independent
check of field_iga.operator (field_iga.potential.solve_potential_reference, tests, benchmarks.field_iga); the runs
assemble with field_iga.operator.
"""
import numpy as np
import scipy.sparse as sp

from field_iga.patches import DegenerateParametrisation
from field_iga.quadrature import cell_batches, face_area, membrane_batches


def sparse_matrix(blocks, n):
    """The CSR matrix summing the cell blocks (rows, cols, K)."""
    rows = np.concatenate([np.broadcast_to(d[:, :, None], k.shape).ravel() for d, _, k in blocks])
    cols = np.concatenate([np.broadcast_to(e[:, None, :], k.shape).ravel() for _, e, k in blocks])
    data = np.concatenate([k.ravel() for _, _, k in blocks])
    return sp.coo_matrix((data, (rows, cols)), shape=(n, n)).tocsr()


def _by_element(blocks):
    """Sum the cell blocks that lie in one solution element (same unknowns) before the sparse sum: the quadrature
    cells also split at the map's knots, and summing (cells x n_loc^2) triplets in scipy was the slowest step."""
    dofs = np.concatenate([b[0] for b in blocks])
    K = np.concatenate([b[2] for b in blocks])
    keys = np.concatenate([b[3] for b in blocks])
    order = np.argsort(keys, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(keys[order]) != 0])
    first = order[starts]
    return [(dofs[first], dofs[first], np.add.reduceat(K[order], starts, axis=0))]


def _weighted_gram(N, w):
    """sum_g N_ga w_g N_gb for every cell: (c, g, a), (c, g) -> (c, a, b)."""
    return (N * w[..., None]).transpose(0, 2, 1) @ N


def inverse_3x3(J):
    """det J and J^{-1} of (..., 3, 3) by cofactors: rows of J^{-1} are (b x c, c x a, a x b) / det for the columns
    a, b, c of J. Written out because LAPACK's batched inverse of many 3 x 3 matrices was 100x slower here."""
    a, b, c = J[..., 0], J[..., 1], J[..., 2]
    bc, ca, ab = np.cross(b, c), np.cross(c, a), np.cross(a, b)
    det = np.einsum("...i,...i->...", a, bc)
    return det, np.stack([bc, ca, ab], axis=-2) / det[..., None, None]


def stiffness_blocks(ps, coefficient, n_gauss=None, stats=None):
    """Element blocks (dofs, dofs, K_e) of int coefficient grad N_a . grad N_b dOmega over the patch.

    With J the map's Jacobian, grad N = J^{-T} grad_xi N, so K_e = sum_g grad_xi N_a G grad_xi N_b with
    G = coefficient w_g det J J^{-1} J^{-T}. det J <= 0 at a point is a degenerate map: refused.
    """
    blocks, det_min, det_max, shape_min = [], np.inf, 0.0, np.inf
    for b in cell_batches(ps, n_gauss):
        det, Jinv = inverse_3x3(b.J)
        det_min, det_max = min(det_min, det.min()), max(det_max, det.max())
        # scaled Jacobian det J / (|X_u| |X_v| |X_w|): 1 for orthogonal directions, -> 0 for flat cells
        shape_min = min(shape_min, float((det / np.prod(np.linalg.norm(b.J, axis=-2), axis=-1)).min()))
        if det.min() <= 0.0:
            i = np.unravel_index(np.argmin(det), det.shape)
            raise DegenerateParametrisation(
                f"{ps.patch.name} patch: det J = {det[i]:.3g} <= 0 at (u, v, w) = {np.round(b.uvw[i], 4).tolist()},"
                f" x = {np.round(b.X[i], 4).tolist()} um: the membrane is not star-shaped enough for this map")
        G = (b.weight * det)[..., None, None] * (Jinv @ Jinv.transpose(0, 1, 3, 2))  # (c, g, 3, 3)
        H = (b.dN[:, :, :, None, :] @ G[:, None])[:, :, :, 0]  # G grad_xi N_l, (c, l, g, 3)
        n_c, n_loc, n_g, _ = b.dN.shape
        K = b.dN.reshape(n_c, n_loc, 3 * n_g) @ H.reshape(n_c, n_loc, 3 * n_g).transpose(0, 2, 1)
        blocks.append((b.dofs, b.dofs, K, b.element))
    # real products; the constant complex coefficient multiplies the summed element matrices
    blocks = [(d, e, coefficient * k) for d, e, k in _by_element(blocks)]
    if stats is not None:
        stats[f"det_J_min_{ps.patch.name}"] = float(det_min)
        stats[f"det_J_ratio_{ps.patch.name}"] = float(det_min / det_max)
        stats[f"scaled_jacobian_min_{ps.patch.name}"] = shape_min
    return blocks


def membrane_blocks(discretisation, admittance, n_gauss=None):
    """int_gamma Y [[Phi]] [[dPhi]] dgamma, [[Phi]] = Phi_out - Phi_in (eq. 39): interior face w = 1 against fluid
    face w = 0 at the same (u, v), on the union of both sides' breakpoints."""
    blocks = []
    for b_in, b_out, da in membrane_batches(discretisation, n_gauss):
        dofs = np.concatenate([b_out.dofs, b_in.dofs], axis=1)
        c = np.concatenate([b_out.N, -b_in.N], axis=2)  # [[N]]
        blocks.append((dofs, dofs, _weighted_gram(c, da), b_in.element.astype(np.int64) * 2 ** 31 + b_out.element))
    return [(d, e, admittance * k) for d, e, k in _by_element(blocks)]


def face_mass(ps, fixed, ranges, coefficient, n_gauss=None, data=None):
    """Blocks of int coefficient N_a N_b dS over a face part, and the load int coefficient g N_a dS if data = g."""
    direction = next(iter(fixed))
    blocks, loads = [], []
    for b in cell_batches(ps, n_gauss, fixed, ranges):
        dS = b.weight * face_area(b, direction)
        blocks.append((b.dofs, b.dofs, _weighted_gram(b.N, dS), b.element))
        if data is not None:
            g = np.asarray(data(b.X.reshape(-1, 3))).reshape(dS.shape)
            loads.append((b.dofs, coefficient * np.einsum("cga,cg->ca", b.N, dS * g)))
    return [(d, e, coefficient * k) for d, e, k in _by_element(blocks)], loads


def load_vector(loads, n):
    out = np.zeros(n, dtype=complex)
    for dofs, f in loads:
        np.add.at(out, dofs.ravel(), f.ravel())
    return out

