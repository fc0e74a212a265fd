"""Phi and grad Phi of one side at points on the exact (NURBS) membrane, taken from that side's cells only.

The FEM membrane only approximates the NURBS surface, so a point on the surface may lie in the other region or
just outside the mesh. Each point is therefore given to the cell of the side's region (among those touching the
membrane) that is "least outside": the one whose reference coordinates X (exact pull-back, Newton on curved
cells) maximise min(X_1, X_2, X_3, 1 - X_1 - X_2 - X_3); that cell's polynomial is then evaluated, extrapolated by
O(h^2) (P1) or O(h^3) (P2) where the point lies outside it. Ties are broken by the cell centroid, and the choice
is made over the gathered candidates of all ranks, so every rank gets the same values whatever the partition.
"""
import numpy as np
from scipy.spatial import cKDTree

from field_fem import _dolfinx

N_CANDIDATES = 12
NEWTON_STEPS = 12
NEWTON_TOLERANCE = 1e-8


def pull_back(nodes, points, geometry_degree):
    """Reference coordinates X (n, 3) with x_cell(X) = point, for each (cell nodes (n, n_g, 3), point) pair."""
    vertices = nodes[:, :4]
    J = np.transpose(vertices[:, 1:] - vertices[:, :1], (0, 2, 1))
    X = np.linalg.solve(J, points - vertices[:, 0])
    if geometry_degree == 1:
        return X
    active = np.arange(len(X))
    for _ in range(NEWTON_STEPS):
        N, dN = _dolfinx.lagrange_tabulate(geometry_degree, X[active])
        x = np.einsum("qa,qai->qi", N, nodes[active])
        J = np.einsum("qai,qak->qik", nodes[active], dN)
        step = np.linalg.solve(J, (x - points[active])[..., None])[..., 0]
        X[active] -= step
        active = active[np.abs(step).max(axis=1) > NEWTON_TOLERANCE]  # quadratic convergence: done next step
        if len(active) == 0:
            break
    X[active] = np.nan  # not converged (a far candidate): never the chosen cell, lexsort puts NaN last
    return X


def outside_score(X):
    """min of the four barycentric coordinates: >= 0 inside the reference cell, the more negative the further out."""
    return np.minimum(X.min(axis=1), 1.0 - X.sum(axis=1))


def local_side_values(u, cells, points):
    """This rank's best cell per point: (score, centroid (n, 3), phi (n,), grad phi (n, 3))."""
    n = len(points)
    if len(cells) == 0:
        return np.full(n, -np.inf), np.zeros((n, 3)), np.zeros(n, complex), np.zeros((n, 3), complex)
    nodes, values = _dolfinx.cell_polynomials(u, cells)
    geometry_degree = 1 if nodes.shape[1] == 4 else 2
    degree = 1 if values.shape[1] == 4 else 2
    centroids = nodes[:, :4].mean(axis=1)
    k = min(N_CANDIDATES, len(cells))
    _, candidates = cKDTree(centroids).query(points, k=k)
    candidates = candidates.reshape(n, k)
    pair_point = np.repeat(np.arange(n), k)
    X = pull_back(nodes[candidates.ravel()], points[pair_point], geometry_degree)
    score = outside_score(X).reshape(n, k)
    c = centroids[candidates]
    best = np.lexsort((c[..., 2], c[..., 1], c[..., 0], -score), axis=-1)[:, 0]
    chosen = candidates[np.arange(n), best]
    X = X.reshape(n, k, 3)[np.arange(n), best]
    N, dN = _dolfinx.lagrange_tabulate(degree, X)
    Ng, dNg = _dolfinx.lagrange_tabulate(geometry_degree, X)
    J = np.einsum("qai,qak->qik", nodes[chosen], dNg)
    phi = np.einsum("qa,qa->q", N, values[chosen])
    grad_ref = np.einsum("qak,qa->qk", dN, values[chosen])
    grad = np.linalg.solve(np.transpose(J, (0, 2, 1)), grad_ref[..., None])[..., 0]  # J^-T grad_X
    return score[np.arange(n), best], centroids[chosen], phi, grad


def side_values(u, cells, points, comm):
    """Phi (n,) and grad Phi (n, 3) of u at points from the given cells, identical on every rank."""
    local = local_side_values(u, cells, points)
    gathered = comm.allgather(local)
    score = np.stack([g[0] for g in gathered], axis=1)
    centroid = np.stack([g[1] for g in gathered], axis=1)
    if np.any(np.all(np.isinf(score), axis=1)):
        raise ValueError("points: some points found no cell of the side's region (empty region?)")
    best = np.lexsort((centroid[..., 2], centroid[..., 1], centroid[..., 0], -score), axis=-1)[:, 0]
    rows = np.arange(len(points))
    phi = np.stack([g[2] for g in gathered], axis=1)[rows, best]
    grad = np.stack([g[3] for g in gathered], axis=1)[rows, best]
    return phi, grad
