"""The membrane's mid-edge nodes placed as gmsh's setOrder(2) places them, without its OCC projections.

gmsh 4.8's setOrder (Mesh/HighOrder.cpp) puts the mid-edge node of an edge on a curve at the point of equal arc
length from its ends (Newton on L(u0, u) = L(u, u1), each length a 10-point Gauss-Legendre sum of |x'|, the Jacobian
a forward difference of step 1e-5 (u1 - u0), stopped at |du| < 1e-6), the node of an edge on a surface at the
surface point closest to the chord's midpoint, and any other node at the chord's midpoint. Straight second order
(Mesh.SecondOrderLinear) gives the last; this module redoes the first two for the membrane, the one curved face:
its boundary curves by the same Newton through gmsh's own curve derivatives, its face edges by the caller's closest
points on the NURBS patch gmsh meshed (OCC's projections were setOrder's cost: 1.3 ms a node). Measured on the default run's four meshes: the
nodes agree with setOrder's to 3.6e-15 um (curves) and 2.0e-13 um (face; the projections' tolerance), every other
node to 8.9e-16, in 0.06-0.1 s instead of setOrder's 0.45-0.6 s CPU.
"""
from __future__ import annotations

import gmsh
import numpy as np

# gmsh's rule (HighOrder.cpp computeEquidistantParameters): its precision, iteration limit, quadrature and step
PRECISION, MAX_ITERATIONS, GAUSS_POINTS, FD_STEP = 1e-6, 49, 10, 1e-5
_T, _W = np.polynomial.legendre.leggauss(GAUSS_POINTS)


class NotAsGmsh(Exception):
    """gmsh's Newton would take its under-relaxed branch here: leave the curving to gmsh."""


def _length(curve, u0, u1):
    """GEdge::length(u0, u1, 10), term by term in gmsh's order."""
    ui = u0[:, None] * 0.5 * (1.0 - _T) + u1[:, None] * 0.5 * (1.0 + _T)
    der = np.reshape(gmsh.model.getDerivative(1, curve, ui.ravel().tolist()), (-1, GAUSS_POINTS, 3))
    d = np.sqrt((der ** 2).sum(axis=-1))
    rapJ = (u1 - u0) * 0.5
    L = np.zeros(len(u0))
    for i in range(GAUSS_POINTS):
        L = L + d[:, i] * _W[i] * rapJ
    return L


def _equal_arc_length(curve, umin, umax):
    """The parameter of the mid-edge node of each edge [umin, umax] of the curve, as gmsh's Newton finds it."""
    eps = (umax - umin) * FD_STEP
    u = umin + (umax - umin) / 2
    active = np.ones(len(u), bool)
    for _ in range(MAX_ITERATIONS):
        a = np.flatnonzero(active)
        R = _length(curve, u[a], umax[a]) - _length(curve, umin[a], u[a])
        shifted = u[a] + eps[a]
        Rp = _length(curve, shifted, umax[a]) - _length(curve, umin[a], shifted)
        step = R / ((Rp - R) / eps[a])
        u[a] = (shifted - eps[a]) - step  # gmsh adds eps and takes it off again: that round-off too
        if np.any((u[a] < umin[a]) | (u[a] > umax[a])):
            raise NotAsGmsh(f"curve {curve}: a node left its edge")
        active[a[np.abs(step) < PRECISION]] = False
        if not active.any():
            return u
    raise NotAsGmsh(f"curve {curve}: Newton did not converge in {MAX_ITERATIONS} iterations")


def _end_parameter(curve, x):
    """A curve's end node's parameter: the bound of the end it is (reparamMeshVertexOnEdge)."""
    low, high = gmsh.model.getParametrizationBounds(1, curve)
    ends = np.reshape(gmsh.model.getValue(1, curve, [low[0], high[0]]), (2, 3))
    return low[0] if np.abs(x - ends[0]).max() <= np.abs(x - ends[1]).max() else high[0]


def membrane_midpoints(face, project):
    """{mid-edge node tag or (end, end) node tags: (point, parameters)} of the membrane face's edges, as gmsh's
    curved setOrder places them (a second-order mesh: keyed by the node; a first-order one: by the edge's sorted
    ends). project(x (n, 3)) -> (points (n, 3), (u, v) (n, 2)): the closest points on the membrane's surface."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    x = dict(zip(tags.tolist(), np.reshape(coords, (-1, 3))))
    placed = {}  # key -> (point, parametric coordinates)
    for _, curve in gmsh.model.getBoundary([(2, face)], oriented=False):
        _, _, nodes = gmsh.model.mesh.getElements(1, curve)
        if not len(nodes):
            continue  # the collapsed pole
        lines = np.asarray(nodes[0], dtype=np.int64)
        lines = lines.reshape(-1, 3 if _second_order(1, curve) else 2)
        inner, _, inner_u = gmsh.model.mesh.getNodes(1, curve, includeBoundary=False, returnParametricCoord=True)
        u_of = dict(zip(inner.tolist(), np.asarray(inner_u).tolist()))
        u = np.array([[u_of[t] if t in u_of else _end_parameter(curve, x[t]) for t in line[:2]] for line in lines])
        mid = _equal_arc_length(curve, u.min(axis=1), u.max(axis=1))
        points = np.reshape(gmsh.model.getValue(1, curve, mid.tolist()), (-1, 3))
        placed.update({_key(line): (p, [m]) for line, p, m in zip(lines, points, mid)})
    _, _, nodes = gmsh.model.mesh.getElements(2, face)
    n_nodes = 6 if _second_order(2, face) else 3
    triangles = np.asarray(nodes[0], dtype=np.int64).reshape(-1, n_nodes)
    edges = {}
    for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        for t in triangles:
            key = _key(t[[i, j, 3 + k]] if n_nodes == 6 else t[[i, j]])
            if key not in placed:
                edges[key] = (int(t[i]), int(t[j]))
    keys = list(edges)
    ends = np.array([edges[k] for k in keys])
    chord = 0.5 * np.array([x[b] for b in ends[:, 1]]) + (1.0 - 0.5) * np.array([x[a] for a in ends[:, 0]])
    points, uv = project(chord)
    placed.update({k: (p, list(w)) for k, p, w in zip(keys, points, uv)})
    return placed


def _second_order(dim, tag) -> bool:
    types, _, _ = gmsh.model.mesh.getElements(dim, tag)
    return gmsh.model.mesh.getElementProperties(types[0])[2] == 2


def _key(line):
    """A second-order edge by its mid node's tag, a first-order one by its sorted ends."""
    return int(line[2]) if len(line) == 3 else (int(min(line)), int(max(line)))


def curve_membrane(face, project):
    """After setOrder(2) with Mesh.SecondOrderLinear = 1: move the membrane face's mid-edge nodes (and those of its
    boundary curves) where gmsh's curved setOrder puts them (project: see membrane_midpoints). Raises NotAsGmsh
    where gmsh would leave its plain rule (the caller then lets gmsh curve)."""
    placed = membrane_midpoints(face, project)
    for tag, (point, parametric) in placed.items():
        gmsh.model.mesh.setNode(tag, point.tolist(), [float(v) for v in parametric])
    return len(placed)
