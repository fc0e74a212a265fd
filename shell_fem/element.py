"""The basic shell triangle (BST) of Onate and Zarate (2000, Int. J. Numer. Meth. Engng 47, 557-603) as a
"quadrature" of shell_iga: one point per triangle whose local state s = (x, g_1, g_2, g_11, g_12, g_22) is linear in
the six patch nodes, so shell_iga's integrands (eqs. 15-25) and assembly apply unchanged.

Why this scheme: it gives the whole curvature tensor chi_ab = B_ab - b_ab (eq. 6) per triangle, so the Helfrich
integrand of shell_iga (J = G^ab chi_ab and the Gaussian term k_g det chi / det G, eq. 22) is evaluated as it is for
the IGA shell; a discrete Helfrich energy of the cotangent-Laplacian kind (Julicher 1996) gives the mean curvature
only, and its reference state would need a spontaneous curvature per node to be bending-free.

Per triangle, in orthonormal coordinates xi of its reference plane with xi_1 along the projected meridian (the
link frame E1 of shell_iga, which lies along G_1 = dX/du, Figure 1c):
  x, g_1, g_2: the linear (constant strain) interpolation of the three vertices, at the centroid;
  g_ab: the second derivatives of the quadratic interpolation of the six patch nodes (vertices and the vertices
        opposite its edges), projected onto the reference plane; constant over the patch.
Then G_ab = I, A = 1 and the point weight is the triangle's reference area; beta_ab = g_ab . (g_1 x g_2) gives the
BST curvature b_ab = x_,ab . t_3 with t_3 the triangle's own normal. The reference curvature B_ab is the same
operator on the reference positions, so the reference is bending-free exactly. For the enclosed volume (eq. 8)
x . (g_1 x g_2) is constant on a flat triangle, so the one-point rule integrates the polyhedron's volume exactly.
"""
import numpy as np

from shell_iga.quadrature import SurfaceQuadrature


def meridian_directions(X_centroid, surface, step=1e-6):
    """Unit meridian tangents dX/dt (t the angle from the +x pole) of the exact surface at the directions of the
    centroids (the link frame's E1 of shell_iga); `surface` maps unit directions onto the surface."""
    d = X_centroid / np.linalg.norm(X_centroid, axis=1)[:, None]
    t = np.arctan2(np.hypot(d[:, 1], d[:, 2]), d[:, 0])
    phi = np.arctan2(d[:, 2], d[:, 1])

    def point(t):
        return surface(np.stack([np.cos(t), np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi)], axis=1))

    tangent = point(t + step) - point(t - step)
    return tangent / np.linalg.norm(tangent, axis=1)[:, None]


def bst_quadrature(X_patch_nodes, patches, frame_direction):
    """SurfaceQuadrature of the BST: ctrl = patches (n_tri, 6), R, dR, ddR from the reference positions
    X_patch_nodes (nodes and ghosts), xi_1 along frame_direction (n_tri, 3) projected onto each triangle's plane."""
    P = X_patch_nodes[patches]  # (t, 6, 3)
    X1, X2, X3 = P[:, 0], P[:, 1], P[:, 2]
    normal = np.cross(X2 - X1, X3 - X1)
    area = 0.5 * np.linalg.norm(normal, axis=1)
    N = normal / (2.0 * area[:, None])
    E1 = frame_direction - np.einsum("tk,tk->t", frame_direction, N)[:, None] * N
    E1 /= np.linalg.norm(E1, axis=1)[:, None]
    E2 = np.cross(N, E1)
    rel = P - X1[:, None]
    xi = np.stack([np.einsum("tnk,tk->tn", rel, E1), np.einsum("tnk,tk->tn", rel, E2)], axis=-1)  # (t, 6, 2)
    # linear shape functions of the vertices: grad N_i = (rot of the opposite edge) / (2 area)
    x1, x2, x3 = xi[:, 0], xi[:, 1], xi[:, 2]
    grad = np.stack([x2 - x3, x3 - x1, x1 - x2], axis=1)  # edge opposite each vertex, (t, 3, 2)
    dR = np.zeros((len(P), 6, 2))
    dR[:, :3, 0] = grad[..., 1] / (2.0 * area[:, None])
    dR[:, :3, 1] = -grad[..., 0] / (2.0 * area[:, None])
    # quadratic through the six nodes: monomials (1, xi1, xi2, xi1^2, xi1 xi2, xi2^2), N = mono @ V^-1
    u, v = xi[..., 0], xi[..., 1]
    V = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)  # (t, node, monomial)
    C = np.linalg.inv(V)  # (t, monomial, node)
    ddR = np.stack([2.0 * C[:, 3], C[:, 4], 2.0 * C[:, 5]], axis=-1)  # (t, 6, 3)
    R = np.zeros((len(P), 6))
    R[:, :3] = 1.0 / 3.0
    n = len(P)
    return SurfaceQuadrature(ctrl=np.asarray(patches), R=R, dR=dR, ddR=ddR, weight=area, uv=np.zeros((n, 2)),
                             element=np.arange(n))
