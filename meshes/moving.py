"""Moving an existing field mesh with the membrane instead of meshing the domain again.

The membrane nodes are put at given targets on the new surface (the caller keeps their NURBS parameters); every
other node moves by the harmonic extension of that displacement, one component at a time. The Laplacian is
stiffened by 1/|cell volume| (Jasak and Tukovic's choice), so the small cells at the membrane are carried almost
rigidly and the large far cells absorb the motion. On the planes of the box the component normal to the plane is
held at zero, so nodes slide along the symmetry planes, the walls and the electrode.
"""
import time
from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from meshes.domain import MEMBRANE, OUTER_X, OUTER_Y, SYM_X, SYM_Y, SYM_Z, TOP, MeshData
from meshes.quality import MeshQualityError, check_quality, jacobian_ratio, mean_ratio
from meshes.simplex import TETRAHEDRON_EDGES, TRIANGLE_EDGES

# Facet tags whose plane is normal to axis 0, 1, 2.
_PLANES = ((SYM_X, OUTER_X), (SYM_Y, OUTER_Y), (SYM_Z, TOP))


def membrane_nodes(mesh_data: MeshData) -> np.ndarray:
    """Indices of the nodes on the membrane facets (vertices and, at order 2, mid-edge nodes)."""
    return np.unique(mesh_data.facets[mesh_data.facet_tags == MEMBRANE])


class MeshMover:
    """The stiffened Laplacian of one mesh topology, factorised once per component, and the moves it makes.

    The cells keep their topology and tags; only the points change. Node sets are fixed at construction: the
    membrane nodes (all components prescribed) and the nodes of each box plane (its normal component zero).
    """

    def __init__(self, mesh_data: MeshData, membrane: np.ndarray):
        self.mesh, self.membrane = mesh_data, np.asarray(membrane)
        self.vertices = vertices = np.unique(mesh_data.cells[:, :4])
        local = np.full(len(mesh_data.points), -1)
        local[vertices] = np.arange(len(vertices))
        K = _stiffened_laplacian(mesh_data.points, mesh_data.cells[:, :4], local, len(vertices))
        on_membrane = np.zeros(len(mesh_data.points), bool)
        on_membrane[self.membrane] = True
        self.solvers = []
        for tags in _PLANES:
            fixed = on_membrane.copy()
            fixed[np.unique(mesh_data.facets[np.isin(mesh_data.facet_tags, tags)])] = True
            free, held = np.flatnonzero(~fixed[vertices]), np.flatnonzero(fixed[vertices])
            K_free = K[free]
            self.solvers.append((free, held, splu(K_free[:, free].tocsc()), K_free[:, held]))
        ends = mesh_data.facets[mesh_data.facet_tags == MEMBRANE][:, np.array(TRIANGLE_EDGES)].reshape(-1, 2)
        self.membrane_edges = np.unique(np.sort(ends, axis=1), axis=0)
        self.edge_lengths = self._edge_lengths(mesh_data.points)
        if mesh_data.order == 2:
            edges = np.array(TETRAHEDRON_EDGES)
            mid = mesh_data.cells[:, 4:].ravel()
            ends = mesh_data.cells[:, edges].reshape(-1, 2)
            keep = ~on_membrane[mid]
            self.mid, self.mid_ends = mid[keep], ends[keep]

    def _edge_lengths(self, points):
        return np.linalg.norm(np.diff(points[self.membrane_edges], axis=1)[:, 0], axis=1)

    def move(self, targets: np.ndarray, min_quality: float = 0.02, min_jacobian: float = 0.0,
             max_stretch: float = np.inf) -> MeshData:
        """The mesh with the membrane nodes at targets (len(membrane), 3).

        MeshQualityError when a cell inverts, its mean ratio falls below min_quality or its Jacobian ratio below
        min_jacobian, or when a membrane edge (corner to corner) has grown or shrunk by more than max_stretch: the
        mesh no longer has the size the caller asked for on the membrane, so it is time to mesh again.
        """
        t0 = time.perf_counter()
        points = self.mesh.points
        targets = np.asarray(targets, dtype=float)
        if targets.shape != (len(self.membrane), 3):
            raise ValueError(f"targets must be ({len(self.membrane)}, 3), got {targets.shape}")
        d_membrane = np.zeros_like(points)
        d_membrane[self.membrane] = targets - points[self.membrane]
        d_vertex = d_membrane[self.vertices]
        for k, (free, held, lu, K_fh) in enumerate(self.solvers):
            d_vertex[free, k] = lu.solve(-(K_fh @ d_vertex[held, k]))
        displacement = np.zeros_like(points)
        displacement[self.vertices] = d_vertex
        if self.mesh.order == 2:
            displacement[self.mid] = 0.5 * displacement[self.mid_ends].sum(axis=1)
        displacement[self.membrane] = d_membrane[self.membrane]
        moved = points + displacement
        shape, curvature = mean_ratio(moved, self.mesh.cells), jacobian_ratio(moved, self.mesh.cells)
        check_quality(shape, curvature, min_quality)
        if curvature.min() < min_jacobian:
            raise MeshQualityError(f"curved cells: min Jacobian ratio {curvature.min():.3g} < {min_jacobian:.3g}")
        stretch = self._edge_lengths(moved) / self.edge_lengths
        if max(stretch.max(), 1.0 / stretch.min()) > max_stretch:
            raise MeshQualityError(f"membrane edges stretched {stretch.min():.3g} .. {stretch.max():.3g}, beyond "
                                   f"a factor {max_stretch}")
        stats = replace(self.mesh.stats, min_quality=float(shape.min()), mean_quality=float(shape.mean()),
                        min_jacobian_ratio=float(curvature.min()), mesh_s=time.perf_counter() - t0)
        return replace(self.mesh, points=moved, stats=stats)


def _stiffened_laplacian(points, tets, local, n):
    """sum over cells of |V_c|^-1 int_c grad N_a . grad N_b dx = grad N_a . grad N_b (P1 on the corners)."""
    x = points[tets]
    J = np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1))  # columns x_i - x_0
    grads_ref = np.vstack([-np.ones(3), np.eye(3)])  # d lambda_a / d xi, (4, 3)
    G = np.einsum("ak,cki->cai", grads_ref, np.linalg.inv(J))  # grad lambda_a = J^-T grad_ref
    Ke = np.einsum("cai,cbi->cab", G, G)
    rows = np.repeat(local[tets], 4, axis=1).ravel()
    cols = np.tile(local[tets], (1, 4)).ravel()
    return sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(n, n))
