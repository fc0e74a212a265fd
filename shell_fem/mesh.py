"""Structured triangulations of the cell octant x, y, z >= 0 and of the whole cell, with the six-node patches of
the basic shell triangle (the element and the vertices opposite its edges in its three neighbours).

The octant is the spherical triangle between the +x (pole), +y and +z (bead tip) directions, subdivided into n^2
triangles on the barycentric grid i + j + k = n of the flat triangle (e_x, e_y, e_z) and projected radially onto
the unit sphere; a direction d maps onto the exact Evans-Fung surface (eq. 52) by the meridian angle t (cos t = d_x)
and the azimuth of (d_y, d_z): X = (f(t), R d_y, R d_z), a polynomial map of d, so the mesh has no polar singularity
(a (u, v) chart collapses the pole row and leaves slivers with aspect ratio ~ n there). Every node lies on the exact
surface. Node (i, j, k) lies on the plane x = 0 when i = 0, y = 0 when j = 0, z = 0 when k = 0.
"""
from dataclasses import dataclass

import numpy as np

from shell_iga.geometry import RBC_RADIUS, RBC_SHAPE, evans_fung_meridian


@dataclass(frozen=True)
class TriangleMesh:
    """Nodes X (n_nodes, 3) on the surface; triangles (n_tri, 3) oriented outward; lattice (n_nodes, 3) integer
    barycentric labels (i, j, k), signed in the mirrored octants; patches (n_tri, 6): the triangle's vertices, then
    the vertex opposite edge (2, 3), (3, 1), (1, 2) in the neighbour across it, an index >= n_nodes naming a ghost;
    ghost_of (n_ghost,) the triangle vertex each ghost mirrors and ghost_plane (n_ghost,) the axis (0, 1, 2) of the
    symmetry plane it is mirrored across. A closed mesh has no ghosts."""

    X: np.ndarray
    triangles: np.ndarray
    lattice: np.ndarray
    patches: np.ndarray
    ghost_of: np.ndarray
    ghost_plane: np.ndarray

    @property
    def n_nodes(self):
        return len(self.X)

    def with_ghosts(self, x):
        """Positions (n_nodes + n_ghost, 3) of nodes x (n_nodes, 3) and their mirror images."""
        ghosts = x[self.ghost_of].copy()
        ghosts[np.arange(len(ghosts)), self.ghost_plane] *= -1.0
        return np.concatenate([x, ghosts])


def _lattice(n):
    """Barycentric labels (i, j, k), i + j + k = n, and the n^2 triangles of the grid, counter-clockwise about
    e_x + e_y + e_z (outward on the octant)."""
    i, j = (a.ravel() for a in np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"))
    keep = i + j <= n
    i, j = i[keep], j[keep]
    labels = np.stack([i, j, n - i - j], axis=1)
    index = -np.ones((n + 1, n + 1), dtype=np.int64)
    index[i, j] = np.arange(len(i))
    a, b = (x.ravel() for x in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    up = a + b <= n - 1
    down = a + b <= n - 2
    # in the (i, j) plane e_x -> e_y -> e_z runs counter-clockwise about the outward normal
    tri_up = np.stack([index[a[up], b[up]], index[a[up] + 1, b[up]], index[a[up], b[up] + 1]], axis=1)
    tri_down = np.stack([index[a[down] + 1, b[down]], index[a[down] + 1, b[down] + 1], index[a[down], b[down] + 1]],
                        axis=1)
    return labels, np.concatenate([tri_up, tri_down])


def surface_map(shape, radius):
    """The map of unit directions d (m, 3) onto the sphere of that radius or the Evans-Fung cell (eq. 52)."""
    if shape == "sphere":
        return lambda d: radius * d
    if shape != "rbc":
        raise ValueError(f"shape must be 'rbc' or 'sphere', got {shape!r}")

    def rbc(d):
        t = np.arctan2(np.hypot(d[:, 1], d[:, 2]), d[:, 0])
        x, _ = evans_fung_meridian(t, radius, *RBC_SHAPE)
        # cos(pi/2) is 6e-17: the rim nodes on the plane x = 0 exactly
        return np.stack([np.where(d[:, 0] == 0.0, 0.0, x), radius * d[:, 1], radius * d[:, 2]], axis=1)

    return rbc


def directions(lattice):
    """Unit directions of the lattice nodes: the flat barycentric point projected onto the sphere."""
    d = np.asarray(lattice, dtype=float)
    return d / np.linalg.norm(d, axis=1)[:, None]


def tip_graded(d, ratio):
    """Directions d (m, 3) pulled toward the bead tip +z: the angle a from +z becomes (pi/2) G(2a/pi) with
    G(s) = s (1 + (ratio - 1) s) / ratio, so elements at the tip are `ratio` times smaller and at the plane z = 0
    (2 - 1/ratio) times larger than on the uniform grid; the azimuth about z is kept, so are the three symmetry
    planes (zeros of d stay exact)."""
    if not ratio >= 1:
        raise ValueError(f"ratio must be >= 1, got {ratio}")
    s = np.arccos(np.clip(d[:, 2], -1.0, 1.0)) / (0.5 * np.pi)
    a = 0.5 * np.pi * s * (1.0 + (ratio - 1.0) * s) / ratio
    rho = np.hypot(d[:, 0], d[:, 1])
    scale = np.divide(np.sin(a), rho, out=np.zeros_like(rho), where=rho > 0)
    graded = np.stack([d[:, 0] * scale, d[:, 1] * scale, np.cos(a)], axis=1)
    graded[d == 0] = 0.0
    return graded


def _patches(triangles, n_nodes):
    """Six-node patches; for an edge without a neighbour, -1 - (vertex opposite it in the triangle itself)."""
    n_tri = len(triangles)
    # edge e of a triangle joins vertices (e+1, e+2) and is opposite vertex e
    a = triangles[:, [1, 2, 0]].ravel()
    b = triangles[:, [2, 0, 1]].ravel()
    key = np.minimum(a, b).astype(np.int64) * n_nodes + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    same = np.flatnonzero(sorted_key[1:] == sorted_key[:-1])
    if np.any(np.bincount(np.searchsorted(sorted_key, sorted_key[same]), minlength=len(key)) > 1):
        raise ValueError("triangles: an edge is shared by more than two triangles")
    opposite = triangles.ravel()  # vertex opposite each edge (same ordering as key: triangle t, edge e)
    neighbour_vertex = np.full(3 * n_tri, -1, dtype=np.int64)
    first, second = order[same], order[same + 1]
    neighbour_vertex[first] = opposite[second]
    neighbour_vertex[second] = opposite[first]
    missing = neighbour_vertex < 0
    neighbour_vertex[missing] = -1 - opposite[missing]
    return np.concatenate([triangles, neighbour_vertex.reshape(n_tri, 3)], axis=1)


def octant_mesh(n, shape="rbc", radius=RBC_RADIUS, tip_grading=1.0):
    """The octant of the sphere or the Evans-Fung cell on the n x n barycentric grid ((n+1)(n+2)/2 nodes, n^2
    triangles), its boundary patches closed by ghosts mirrored across the symmetry planes; tip_grading > 1 refines
    it toward the bead tip (tip_graded).

    A missing neighbour across an edge on the plane x_m = 0 is the mirror image of the triangle itself, so the ghost
    is the triangle's own opposite vertex reflected across that plane: the whole cell's patch, exactly.
    """
    if int(n) != n or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n}")
    labels, triangles = _lattice(int(n))
    X = surface_map(shape, radius)(tip_graded(directions(labels), tip_grading))
    patches = _patches(triangles, len(labels))
    boundary = np.argwhere(patches[:, 3:] < 0)
    t, e = boundary[:, 0], boundary[:, 1]
    ends = np.stack([triangles[t, (e + 1) % 3], triangles[t, (e + 2) % 3]], axis=1)
    on_plane = (labels[ends[:, 0]] == 0) & (labels[ends[:, 1]] == 0)
    if not np.all(on_plane.sum(axis=1) == 1):
        raise ValueError("octant_mesh: a boundary edge off the symmetry planes")
    ghost_plane = np.argmax(on_plane, axis=1)
    ghost_of = -1 - patches[t, 3 + e]
    patches[t, 3 + e] = len(labels) + np.arange(len(t))
    return TriangleMesh(X, triangles, labels, patches, ghost_of, ghost_plane)


def whole_cell_mesh(octant):
    """The closed mesh of the whole cell: the octant's nodes and triangles mirrored into the eight octants, nodes on
    the planes merged (by their lattice labels), triangles of an odd number of reflections flipped outward."""
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
    lattice = np.concatenate([octant.lattice * s for s in signs])
    X = np.concatenate([octant.X * s for s in signs])
    n = len(octant.lattice)
    triangles = np.concatenate([octant.triangles[:, [0, 2, 1] if np.prod(s) < 0 else [0, 1, 2]] + m * n
                                for m, s in enumerate(signs)])
    unique, first, inverse = np.unique(lattice, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    triangles = inverse[triangles]
    X, lattice = X[first], lattice[first]
    patches = _patches(triangles, len(X))
    if np.any(patches < 0):
        raise ValueError("whole_cell_mesh: the mirrored mesh is not closed")
    empty = np.zeros(0, dtype=np.int64)
    return TriangleMesh(X, triangles, lattice, patches, empty, empty)
