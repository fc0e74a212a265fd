"""Phi and grad Phi of one side at points on the exact (NURBS) membrane, taken from that side's cells only.

The FEM membrane only approximates the NURBS surface, so a point on the surface may lie in the other region or
just outside the mesh. Each point is therefore given to the cell of the side's region (among those touching the
membrane) that is "least outside": the one whose reference coordinates X (exact pull-back, Newton on curved
cells) maximise min(X_1, X_2, X_3, 1 - X_1 - X_2 - X_3); that cell's polynomial is then evaluated, extrapolated by
O(h^2) (P1) or O(h^3) (P2) where the point lies outside it. Ties are broken by the cell centroid, and the choice
is made over the gathered candidates of all ranks, so every rank gets the same values whatever the partition.

On curved cells the exact pull-back (Newton) is taken only for candidates whose straight-sided (affine) pull-back
is within AFFINE_MARGIN of the reference cell; the others keep the affine one, being too far outside to be the
least-outside cell unless every candidate is (a coarse mesh), when the affine extrapolation is what is left.
Curving moves the barycentric coordinates by about delta / h, delta ~ h^2 / (8 rho) the bulge of an edge of
length h on a membrane of curvature radius rho. Measured on the default P2 mesh (0.4 um), at rest and at 2 V: for
every candidate less than 0.05 outside (the only ones that can win) the two scores differ by at most 0.076; with
the margin 0.25, 30 % of the 12 candidates per point need Newton.
"""
import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from field_fem import _dolfinx
from meshes.rows import match_rows  # plain numpy

N_CANDIDATES = 12
AFFINE_MARGIN = 0.25
NEWTON_STEPS = 12
NEWTON_TOLERANCE = 1e-8


def affine_pull_back(vertices, points):
    """Reference coordinates (n, 3) of points in the straight tetrahedra of the cells' four vertices (n, 4, 3)."""
    J = np.transpose(vertices[:, 1:] - vertices[:, :1], (0, 2, 1))
    return np.linalg.solve(J, (points - vertices[:, 0])[..., None])[..., 0]


def pull_back(nodes, points, geometry_degree):
    """Reference coordinates X (n, 3) with x_cell(X) = point, for each (cell nodes (n, n_g, 3), point) pair."""
    X = affine_pull_back(nodes[:, :4], points)
    return X if geometry_degree == 1 else curved_pull_back(nodes, points, X)


def curved_pull_back(nodes, points, X):
    """Newton for x_cell(X) = point on quadratic cells, from the start X (n, 3), which it overwrites and returns."""
    active = np.arange(len(X))
    for _ in range(NEWTON_STEPS):
        N, dN = _dolfinx.lagrange_tabulate(2, X[active])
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


def evaluate_in_cells(nodes, values, X):
    """Phi (n,) and grad Phi (n, 3) at reference coordinates X (n, 3) of cells with geometry nodes (n, n_g, 3) and
    dof values (n, n_d)."""
    geometry_degree = 1 if nodes.shape[1] == 4 else 2
    degree = 1 if values.shape[1] == 4 else 2
    N, dN = _dolfinx.lagrange_tabulate(degree, X)
    return tabulated_values(nodes, values, N, dN, _dolfinx.lagrange_tabulate(geometry_degree, X)[1])


def tabulated_values(nodes, values, N, dN, dNg):
    """evaluate_in_cells with the bases at the points given: N, dN (n, n_d[, 3]) of Phi, dNg (n, n_g, 3) of x."""
    J = np.matmul(np.transpose(nodes, (0, 2, 1)), dNg)  # dx_i / dX_k
    phi = np.einsum("qa,qa->q", N, values)
    grad_ref = np.einsum("qak,qa->qk", dN, values)
    return phi, np.linalg.solve(np.transpose(J, (0, 2, 1)), grad_ref[..., None])[..., 0]  # J^-T grad_X


class AnchoredSide:
    """Phi (n,) and grad Phi (n, 3) of one side at points given by the mesh-point indices of their cell's four
    corners (n, 4) and their barycentric coordinates over them (n, 4), identical on every rank (a collective call).

    No search: the rank that owns the cell evaluates its polynomial at those reference coordinates (so the value
    moves smoothly with the mesh), the others add zero. cells: this rank's owned candidate cells. Which cell holds a
    point, its reference coordinates and the bases there depend only on the mesh's topology and the anchors, so they
    are found once and serve every solution on every move of the mesh (a gmsh mesh's anchors are fixed:
    meshes.anchors); a sample then costs the cells' Jacobians and two contractions.
    """

    def __init__(self, msh, cells, corners, barycentric, comm):
        self.n, self.comm, self.tables = len(corners), comm, {}
        self.hit, self.cells, self.X = np.zeros(0, int), np.zeros(0, np.int32), np.zeros((0, 3))
        found = np.zeros(self.n)
        if len(cells):
            vertices = _dolfinx.cell_vertex_input_indices(msh, cells)  # (n_c, 4), dolfinx order
            hit, local = match_rows(np.sort(corners, axis=1), np.sort(vertices, axis=1))
            same = vertices[local][:, :, None] == corners[hit][:, None, :]  # (m, 4 local vertices, 4 corners)
            self.hit, self.cells = hit, cells[local]
            self.X = np.einsum("mkj,mj->mk", same, barycentric[hit])[:, 1:]
            found[hit] = 1.0
        comm.Allreduce(MPI.IN_PLACE, found)
        if not np.all(found == 1.0):
            raise ValueError(f"{int(np.sum(found != 1.0))} anchored points found no cell (or more than one)")

    def _tabulated(self, n_nodes):
        """Lagrange values and gradients at the points (n_nodes 4 or 10: degree 1 or 2), tabulated once."""
        if n_nodes not in self.tables:
            self.tables[n_nodes] = _dolfinx.lagrange_tabulate(1 if n_nodes == 4 else 2, self.X)
        return self.tables[n_nodes]

    def values(self, u):
        out = np.zeros((self.n, 4), complex)  # Phi, grad Phi: one reduction
        if len(self.hit):
            nodes, values = _dolfinx.cell_polynomials(u, self.cells)
            phi, grad = tabulated_values(nodes, values, *self._tabulated(values.shape[1]),
                                         self._tabulated(nodes.shape[1])[1])
            out[self.hit, 0], out[self.hit, 1:] = phi, grad
        self.comm.Allreduce(MPI.IN_PLACE, out)
        return out[:, 0], out[:, 1:]


def local_side_values(u, cells, points):
    """This rank's N_CANDIDATES cells nearest to each point (by centroid), each with its distance, score, centroid,
    phi and grad phi: arrays (n, k), (n, k), (n, k, 3), (n, k), (n, k, 3)."""
    n, k = len(points), N_CANDIDATES
    if len(cells) == 0:
        return (np.full((n, k), np.inf), np.full((n, k), -np.inf), np.zeros((n, k, 3)), np.zeros((n, k), complex),
                np.zeros((n, k, 3), complex))
    nodes, values = _dolfinx.cell_polynomials(u, cells)
    geometry_degree = 1 if nodes.shape[1] == 4 else 2
    centroids = nodes[:, :4].mean(axis=1)
    k_local = min(k, len(cells))
    distance, candidates = cKDTree(centroids).query(points, k=k_local)
    distance, candidates = distance.reshape(n, k_local), candidates.reshape(n, k_local)
    pair_point = np.repeat(np.arange(n), k_local)
    chosen = candidates.ravel()
    X = affine_pull_back(nodes[chosen, :4], points[pair_point])
    if geometry_degree == 2:
        near = np.flatnonzero(outside_score(X) > -AFFINE_MARGIN)
        X[near] = curved_pull_back(nodes[chosen[near]], points[pair_point[near]], X[near])
    score = outside_score(X)
    X = np.nan_to_num(X)  # a candidate whose pull-back failed: its score is NaN and it is never chosen
    phi, grad = evaluate_in_cells(nodes[chosen], values[chosen], X)
    pad = k - k_local  # a rank with fewer cells than k pads with candidates that are never chosen
    out = [distance, score.reshape(n, k_local), centroids[candidates], phi.reshape(n, k_local),
           grad.reshape(n, k_local, 3)]
    fill = (np.inf, -np.inf, 0.0, 0.0, 0.0)
    return tuple(np.concatenate([a, np.full((n, pad) + a.shape[2:], f, dtype=a.dtype)], axis=1)
                 for a, f in zip(out, fill))


def side_values(u, cells, points, comm):
    """Phi (n,) and grad Phi (n, 3) of u at points from the given cells, identical on every rank.

    The candidates of all ranks are pooled and cut back to the N_CANDIDATES nearest (by centroid distance, ties by
    centroid), which is the set one process would use; the least-outside cell among them is chosen. So the choice,
    and the value, do not depend on the partition.
    """
    gathered = comm.allgather(local_side_values(u, cells, points))
    distance, score, centroid, phi, grad = (np.concatenate([g[i] for g in gathered], axis=1) for i in range(5))
    if np.any(np.all(np.isinf(distance), axis=1)):
        raise ValueError("points: some points found no cell of the side's region (empty region?)")
    rows = np.arange(len(points))[:, None]
    nearest = np.lexsort((centroid[..., 2], centroid[..., 1], centroid[..., 0], distance), axis=-1)[:, :N_CANDIDATES]
    score, centroid = score[rows, nearest], centroid[rows, nearest]
    score = np.where(np.isnan(score), -np.inf, score)
    best = nearest[rows[:, 0], np.lexsort((centroid[..., 2], centroid[..., 1], centroid[..., 0], -score),
                                          axis=-1)[:, 0]]
    return phi[rows[:, 0], best], grad[rows[:, 0], best]
