"""Kirchhoff-Love shell kinematics at the quadrature points (eqs. 1-14, 29-31): reference bases and link frame,
the local state s = (x, g_1, g_2, g_11, g_12, g_22), strain, curvature change, stretches and enclosed volume.
"""
from dataclasses import dataclass

import numpy as np

from shell_iga.constitutive import LINK_ANGLES

STATE_SLOTS = ("x", "g1", "g2", "g11", "g12", "g22")
"""Order of the six 3-vectors of the local state; each is linear in the control points (eqs. 30-31)."""
X, G1, G2, G11, G12, G22 = range(6)


@dataclass(frozen=True)
class ReferenceGeometry:
    """Reference surface data at every quadrature point (eqs. 1-3), arrays over n_q points.

    G: covariant G_a (n_q, 2, 3); G_contra: contravariant G^a (n_q, 2, 3); metric G_ab and metric_inv G^ab
    (n_q, 2, 2); A (n_q,); G3 (n_q, 3); B: B_ab = G_a,b . G3 (n_q, 2, 2); links: Cartesian link directions
    e(psi) (n_q, 3, 3) and link_contra, their contravariant components e^a = G^a . e (n_q, 3, 2).
    """

    X: np.ndarray
    G: np.ndarray
    G_contra: np.ndarray
    metric: np.ndarray
    metric_inv: np.ndarray
    A: np.ndarray
    G3: np.ndarray
    B: np.ndarray
    links: np.ndarray
    link_contra: np.ndarray


def basis_operator(quad):
    """B = (R, R_,1, R_,2, R_,11, R_,12, R_,22) at every point, shape (n_q, 6, n_loc): s = B x_loc."""
    return np.concatenate([quad.R[:, None, :], np.moveaxis(quad.dR, 2, 1), np.moveaxis(quad.ddR, 2, 1)], axis=1)


def _control_array(quad, ctrl_points, name):
    points = np.asarray(ctrl_points, dtype=float)
    if points.size % 3 or points.size // 3 <= quad.ctrl.max():
        raise ValueError(f"{name} must hold 3 coordinates for each of the {quad.ctrl.max() + 1} or more control "
                         f"points, got shape {points.shape}")
    return points.reshape(-1, 3)


def current_state(quad, x_ctrl):
    """Local state s (n_q, 6, 3) of the control net x_ctrl ((n_ctrl, 3) or flat), slots as STATE_SLOTS."""
    x_ctrl = _control_array(quad, x_ctrl, "x_ctrl")
    # one small matrix product per point: 5.5 ms against einsum's 25 ms on the 40 x 40 net's 21,904 points
    return np.matmul(basis_operator(quad), x_ctrl[quad.ctrl])


def _symmetric_2x2(v11, v12, v22):
    return np.stack([np.stack([v11, v12], axis=-1), np.stack([v12, v22], axis=-1)], axis=-2)


def _dot(a, b):
    return np.einsum("...k,...k->...", a, b)


def reference_geometry(quad, X_ctrl):
    """Reference bases (eqs. 1-3), curvature B_ab and the link frame E1 = G_1/|G_1|, E2 = G3 x E1 (Figure 1c)."""
    s = current_state(quad, X_ctrl)
    G = s[:, G1:G2 + 1]
    normal = np.cross(s[:, G1], s[:, G2])
    A = np.linalg.norm(normal, axis=1)
    G3 = normal / A[:, None]
    metric = np.einsum("qak,qbk->qab", G, G)
    metric_inv = np.linalg.inv(metric)
    G_contra = np.einsum("qab,qbk->qak", metric_inv, G)
    B = _symmetric_2x2(_dot(s[:, G11], G3), _dot(s[:, G12], G3), _dot(s[:, G22], G3))
    E1 = s[:, G1] / np.linalg.norm(s[:, G1], axis=1)[:, None]
    E2 = np.cross(G3, E1)
    links = np.stack([np.cos(psi) * E1 + np.sin(psi) * E2 for psi in LINK_ANGLES], axis=1)
    link_contra = np.einsum("qak,qlk->qla", G_contra, links)
    return ReferenceGeometry(s[:, X], G, G_contra, metric, metric_inv, A, G3, B, links, link_contra)


def current_metric(s):
    """g_ab = g_a . g_b, shape (n_q, 2, 2)."""
    g = s[:, G1:G2 + 1]
    return np.einsum("qak,qbk->qab", g, g)


def normal_and_area(s):
    """Director g3 and area element a = |g_1 x g_2| of the current surface (eq. 2)."""
    normal = np.cross(s[:, G1], s[:, G2])
    a = np.linalg.norm(normal, axis=1)
    return normal / a[:, None], a


def green_lagrange(s, ref):
    """Components eps_ab on G^a (x) G^b of the Green-Lagrange strain (eq. 5)."""
    return 0.5 * (current_metric(s) - ref.metric)


def curvature_change(s, ref):
    """Components chi_ab on G^a (x) G^b of the change of curvature (eq. 6)."""
    g3, _ = normal_and_area(s)
    b = _symmetric_2x2(_dot(s[:, G11], g3), _dot(s[:, G12], g3), _dot(s[:, G22], g3))
    return -(b - ref.B)


def link_stretch(s, ref):
    """Stretch lam_e = sqrt(1 + 2 eps e . e) of the three link directions (eq. 7_1), shape (n_q, 3)."""
    eps = green_lagrange(s, ref)
    return np.sqrt(1.0 + 2.0 * np.einsum("qab,qla,qlb->ql", eps, ref.link_contra, ref.link_contra))


def areal_stretch(s, ref):
    """Lambda = a / A (eq. 7_2)."""
    return normal_and_area(s)[1] / ref.A


def enclosed_volume(s, weight):
    """v = 1/3 int x . g3 Lambda dGamma = 1/3 sum_q w_q x . (g_1 x g_2) (eq. 8)."""
    return float(weight @ _dot(s[:, X], np.cross(s[:, G1], s[:, G2]))) / 3.0
