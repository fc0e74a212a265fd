"""Isoparametric P1/P2 triangles and tetrahedra in gmsh node order: shape functions, Jacobians, measures.

Second-order cells are curved (their mid-edge nodes sit on the CAD surface), so volumes and areas are integrated
with a collapsed Gauss rule instead of the straight-sided formula.
"""

import numpy as np

# gmsh's local edge numbering of the 6-node triangle and the 10-node tetrahedron (mid-edge nodes follow vertices).
TRIANGLE_EDGES = ((0, 1), (1, 2), (2, 0))
TETRAHEDRON_EDGES = ((0, 1), (1, 2), (2, 0), (0, 3), (2, 3), (1, 3))


def _edges(dim):
    return TRIANGLE_EDGES if dim == 2 else TETRAHEDRON_EDGES


def simplex_order(dim, n_nodes):
    """Geometric order (1 or 2) of a simplex of dimension dim with n_nodes nodes."""
    orders = {(2, 3): 1, (2, 6): 2, (3, 4): 1, (3, 10): 2}
    if (dim, n_nodes) not in orders:
        raise ValueError(f"n_nodes={n_nodes} is not a P1/P2 simplex of dimension {dim}")
    return orders[(dim, n_nodes)]


def shape_functions(dim, order, xi):
    """Lagrange shape functions N (n_q, n_nodes) and reference gradients dN (n_q, n_nodes, dim) at xi (n_q, dim)."""
    xi = np.atleast_2d(xi)
    lam = np.column_stack([1.0 - xi.sum(axis=1), xi])  # barycentric coordinates
    dlam = np.vstack([-np.ones(dim), np.eye(dim)])  # d lam_a / d xi_k, (dim + 1, dim)
    if order == 1:
        return lam, np.broadcast_to(dlam, (xi.shape[0], dim + 1, dim)).copy()
    vertex = lam * (2.0 * lam - 1.0)
    dvertex = (4.0 * lam - 1.0)[:, :, None] * dlam[None]
    a, b = np.array(_edges(dim)).T
    edge = 4.0 * lam[:, a] * lam[:, b]
    dedge = 4.0 * (lam[:, a, None] * dlam[None, b] + lam[:, b, None] * dlam[None, a])
    return np.hstack([vertex, edge]), np.concatenate([dvertex, dedge], axis=1)


def collapsed_gauss(dim, n):
    """Gauss rule on the reference simplex (Duffy-collapsed n^dim tensor rule), exact to degree 2n - dim."""
    t, w = np.polynomial.legendre.leggauss(n)
    t, w = 0.5 * (t + 1.0), 0.5 * w
    grids = np.meshgrid(*([t] * dim), indexing="ij")
    weights = np.prod(np.meshgrid(*([w] * dim), indexing="ij"), axis=0).ravel()
    s = [g.ravel() for g in grids]
    if dim == 2:
        xi = np.column_stack([s[0], s[1] * (1.0 - s[0])])
        return xi, weights * (1.0 - s[0])
    xi = np.column_stack([s[0], s[1] * (1.0 - s[0]), s[2] * (1.0 - s[0]) * (1.0 - s[1])])
    return xi, weights * (1.0 - s[0]) ** 2 * (1.0 - s[1])


def jacobians(points, cells, xi):
    """Jacobians dx/dxi (n_c, n_q, 3, dim) of the isoparametric map of each cell at reference points xi."""
    dim = np.atleast_2d(xi).shape[1]
    _, dN = shape_functions(dim, simplex_order(dim, cells.shape[1]), xi)
    # (c, 1, i, a) @ (q, a, k): batched matmul, 5-7x the einsum's speed (0.16 -> 0.03 s for 3198 P2 cells at 20
    # points, the moving mesh's quality check at every move); the sums' order differs by rounding only
    return np.matmul(points[cells].transpose(0, 2, 1)[:, None], dN)


def tetrahedron_volumes(points, cells, n_gauss=3):
    """Signed volume of each (curved) tetrahedron; det J of a P2 map is cubic, so n_gauss=3 is exact."""
    xi, w = collapsed_gauss(3, n_gauss)
    return np.linalg.det(jacobians(points, cells, xi)) @ w


def triangle_areas(points, facets, n_gauss=6):
    """Area of each (curved) triangle embedded in 3D, |J_1 x J_2| integrated by a collapsed Gauss rule."""
    xi, w = collapsed_gauss(2, n_gauss)
    J = jacobians(points, facets, xi)
    return np.linalg.norm(np.cross(J[..., 0], J[..., 1]), axis=-1) @ w


def map_to_cells(points, cells, xi):
    """Physical images (n_c, n_q, 3) of reference points xi under each cell's isoparametric map."""
    dim = np.atleast_2d(xi).shape[1]
    N, _ = shape_functions(dim, simplex_order(dim, cells.shape[1]), xi)
    return np.einsum("cai,qa->cqi", points[cells], N)
