"""Points of the membrane given by their NURBS parameters, anchored to the field mesh: for each (u, v), the membrane
facet that holds it and the reference coordinates of that point in the two cells that share the facet.

A mesh made by gmsh knows the parameters of its membrane nodes (`meshes.moving`), and a moved mesh keeps them. So a
shell quadrature point, known by its (u, v), lies in one fixed facet at fixed facet coordinates for as long as the
mesh lives, however the mesh moves. Sampling the field there makes the traction a smooth function of the control
net: a search for the cell nearest to a point in space switches cells as the membrane moves, a jump of the size of
the discretisation error that the soft modes of the coupled problem amplify (docs/field_methods.md).

Facets are located in the chart zeta = u (cos(pi v / 2), sin(pi v / 2)) rather than in (u, v) itself: u = 0 is the
collapsed pole, one point for every v, where (u, v) is singular and zeta is not.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from meshes.domain import CELL, FLUID, MEMBRANE, MeshData
from meshes.rows import match_rows
from meshes.simplex import shape_functions

N_CANDIDATES = 8
NEWTON_STEPS = 10
SIDES = (CELL, FLUID)


@dataclass(frozen=True)
class MembraneAnchors:
    """Where each of n parameter points sits in the mesh, per side (0: the cell, 1: the fluid).

    corners (2, n, 4): the mesh's point indices of the four corners of the cell holding the point on that side;
    barycentric (2, n, 4): the point's barycentric coordinates over those corners (one of them 0: the point is on
    the membrane face).
    """

    corners: np.ndarray
    barycentric: np.ndarray


def chart(uv):
    """zeta(u, v): regular at the collapsed pole u = 0."""
    uv = np.asarray(uv, dtype=float)
    angle = 0.5 * np.pi * uv[:, 1]
    return uv[:, :1] * np.column_stack([np.cos(angle), np.sin(angle)])


def anchor(mesh: MeshData, nodes: np.ndarray, node_uv: np.ndarray, uv: np.ndarray) -> MembraneAnchors:
    """Anchors of the parameter points uv (n, 2), given the parameters node_uv of the membrane nodes `nodes`."""
    facets = mesh.facets[mesh.facet_tags == MEMBRANE]
    zeta_nodes = np.full((len(mesh.points), 2), np.nan)
    zeta_nodes[nodes] = chart(node_uv)
    zeta_facets = zeta_nodes[facets]  # (m, 3 | 6, 2)
    if np.isnan(zeta_facets).any():
        raise ValueError("node_uv must give the parameters of every membrane facet node")
    xi, best = _locate(zeta_facets, chart(uv), mesh.order)
    lam = np.column_stack([1.0 - xi.sum(axis=1), xi])  # over the facet's corners
    cells = facet_cells(mesh, facets[:, :3])  # (m, 2)
    corners = mesh.cells[cells[best], :4]  # (n, 2, 4)
    # the point's weight on each cell corner: that of the facet corner it is, 0 for the corner off the membrane
    same = corners[:, :, :, None] == facets[best, None, None, :3]  # (n, 2, 4, 3)
    barycentric = np.einsum("nskj,nj->nsk", same, lam)
    return MembraneAnchors(np.ascontiguousarray(corners.transpose(1, 0, 2)),
                           np.ascontiguousarray(barycentric.transpose(1, 0, 2)))


def _locate(zeta_facets, zeta, order):
    """Facet coordinates xi (n, 2) of each point in the least-outside of its nearest facets and that facet's index
    (n,), with the facet's own (quadratic at order 2) map of zeta."""
    centroids = zeta_facets[:, :3].mean(axis=1)
    k = min(N_CANDIDATES, len(centroids))
    _, candidates = cKDTree(centroids).query(zeta, k=k)
    candidates = candidates.reshape(len(zeta), k)
    nodes = zeta_facets[candidates.ravel()]  # (n k, 3 | 6, 2)
    target = np.repeat(zeta, k, axis=0)
    xi = _solve2(np.transpose(nodes[:, 1:3] - nodes[:, :1], (0, 2, 1)), target - nodes[:, 0])
    active = np.arange(len(xi))  # Newton on the points not yet converged only (most are after 2-3 steps)
    for _ in range(NEWTON_STEPS if order == 2 else 0):
        N, dN = shape_functions(2, 2, xi[active])
        corners = nodes[active]
        # batched matmuls, not einsum: 0.32 -> 0.05 s for the default shell's 7056 points x 8 candidates
        residual = (N[:, None, :] @ corners)[:, 0] - target[active]
        step = _solve2(corners.transpose(0, 2, 1) @ dN, residual)
        xi[active] -= step
        active = active[np.abs(step).max(axis=1) >= 1e-13]
        if not len(active):
            break
    score = np.minimum(xi.min(axis=1), 1.0 - xi.sum(axis=1)).reshape(len(zeta), k)
    score[~np.isfinite(score)] = -np.inf  # a candidate flat in the chart (det 0) is never the one
    pick = np.argmax(score, axis=1)
    rows = np.arange(len(zeta))
    return xi.reshape(len(zeta), k, 2)[rows, pick], candidates[rows, pick]


def _solve2(A, b):
    """x with A x = b for stacks of 2 x 2 systems A (n, 2, 2), b (n, 2), by Cramer's rule: np.linalg.solve's LAPACK
    call per matrix took 0.29 of _locate's 0.9 s in a default coupled run (6 calls of 56k systems, idle)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
        return np.column_stack([A[:, 1, 1] * b[:, 0] - A[:, 0, 1] * b[:, 1],
                                A[:, 0, 0] * b[:, 1] - A[:, 1, 0] * b[:, 0]]) / det[:, None]


def facet_cells(mesh: MeshData, triangles: np.ndarray) -> np.ndarray:
    """(m, 2) indices of the cell-side and fluid-side cells that have each triangle (m, 3 corners) as a face."""
    on_facet = np.zeros(len(mesh.points), bool)
    on_facet[triangles] = True
    near = np.flatnonzero(on_facet[mesh.cells[:, :4]].sum(axis=1) >= 3)  # the only cells that can have such a face
    tets = mesh.cells[near, :4]
    faces = np.sort(tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    owner = np.repeat(near, 4)
    wanted = np.sort(triangles, axis=1)
    cells = np.full((len(wanted), 2), -1)
    for s, tag in enumerate(SIDES):
        side = mesh.cell_tags[owner] == tag
        hit, row = match_rows(wanted, faces[side])
        cells[hit, s] = owner[side][row]
    if (cells < 0).any():
        raise ValueError("a membrane facet is not the face of one cell and one fluid cell")
    return cells
