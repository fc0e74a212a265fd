"""The electrical domain of Sec. 3.1 (Fig. 7 octant) around a triangulated membrane: the triangle shell's own
triangles (shell_fem) are the membrane's surface mesh, so the field mesh is conforming to the shell's nodes.

The membrane is a gmsh discrete surface holding exactly the given triangles, bounded by three discrete curves (its
edges on the planes z = 0, x = 0, y = 0, meshed by the given boundary edges) between three discrete points (its
corners on the axes). The box around it is built with gmsh's built-in kernel, which can reference discrete
entities (gmsh tutorial x2): the three axis segments split at the corners, the symmetry faces on either side of
the membrane's curves, the outer walls, and the two volumes bounded by them and the membrane. A discrete surface
has no parametrisation, so at order 2 gmsh puts the membrane's mid-edge nodes at the midpoints of the flat
triangles' edges: the P2 field's membrane is the faceted shell's surface, not a curved one.
"""
import time

import gmsh
import numpy as np
from scipy.spatial import cKDTree

from meshes.domain import (CELL, FACET_TAGS, FLUID, MEMBRANE, OUTER_X, OUTER_Y, SYM_X, SYM_Y, SYM_Z, TOP, MeshData,
                           MeshStats, _check_box, _check_sizes, _extract, _set_size_field)
from meshes.quality import MeshQualityError, check_quality, jacobian_ratio, mean_ratio

# the membrane's boundary curve on each symmetry plane joins the corners on these two axes (counter-clockwise seen
# from outside the octant: z = 0 from +x to +y, x = 0 from +y to +z, y = 0 from +z to +x)
_CURVE_ENDS = {2: (0, 1), 0: (1, 2), 1: (2, 0)}
_SYM_TAG = {0: SYM_X, 1: SYM_Y, 2: SYM_Z}


def octant_boundary(points, triangles):
    """The membrane's corners on the three axes (3,) and, per symmetry plane axis k, its boundary polyline (node
    indices from one corner to the other, _CURVE_ENDS). ValueError when the triangulation does not span the octant
    from plane to plane (an edge used by more than two triangles, a free edge off the planes, a broken chain)."""
    edges = np.sort(triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    if counts.max() > 2:
        raise ValueError("triangles: an edge is shared by more than two triangles")
    free = unique[counts == 1]
    on_plane = points == 0.0  # (n, 3): exactly on the plane x_k = 0 (the caller zeroes the planes' round-off)
    plane = on_plane[free[:, 0]] & on_plane[free[:, 1]]
    if not np.all(plane.sum(axis=1) == 1):
        raise ValueError("triangles: a free edge is not on exactly one symmetry plane")
    corners = []
    for axis in range(3):
        node = np.flatnonzero((on_plane.sum(axis=1) == 2) & ~on_plane[:, axis])
        if len(node) != 1:
            raise ValueError(f"the membrane must meet the axis {'xyz'[axis]} in one node, found {len(node)}")
        corners.append(int(node[0]))
    chains = {}
    for k, (a, b) in _CURVE_ENDS.items():
        chain_edges = free[plane[:, k]]
        neighbours = {}
        for i, j in chain_edges:
            neighbours.setdefault(int(i), []).append(int(j))
            neighbours.setdefault(int(j), []).append(int(i))
        chain, previous = [corners[a]], None
        while chain[-1] != corners[b]:
            step = [j for j in neighbours.get(chain[-1], []) if j != previous]
            if len(step) != 1 or len(chain) > len(chain_edges):
                raise ValueError(f"the membrane's edge on the plane {'xyz'[k]} = 0 is not one chain between the axes")
            previous = chain[-1]
            chain.append(step[0])
        if len(chain) != len(chain_edges) + 1:
            raise ValueError(f"the membrane's edge on the plane {'xyz'[k]} = 0 is not one chain between the axes")
        chains[k] = np.array(chain)
    return np.array(corners), chains


def build_triangulated_domain(points, triangles, box=(25.0, 25.0, 10.0), membrane_size=0.5, growth=0.3,
                              max_size=4.0, order=2, min_quality=0.02):
    """Mesh [0, Lx] x [0, Ly] x [0, Lz] cut by the triangulated octant membrane (points (n, 3) um, triangles
    (m, 3)) into the cell and the fluid; the membrane's facets are the given triangles.

    The first n points of the result are the given points in their order. membrane_size is the size field's value at the membrane (the shell's
    edge length is what the neighbouring cells should match), growing by `growth` per unit distance up to max_size.
    """
    t0 = time.perf_counter()
    box = _check_box(box)
    _check_sizes(membrane_size, growth, max_size, order, min_quality)
    points = np.asarray(points, dtype=float)
    triangles = np.asarray(triangles, dtype=np.int64)
    scale = np.abs(points).max()
    points = np.where(np.abs(points) < 1e-9 * scale, 0.0, points)  # round-off off a symmetry plane
    if points.min() < 0.0 or np.any(points.max(axis=0) >= np.array(box)):
        raise ValueError(f"membrane points span {points.min(axis=0)} .. {points.max(axis=0)}, not inside box {box} "
                         f"below its far faces")
    corners, chains = octant_boundary(points, triangles)
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("triangulated_domain")
        membrane, curves, corner_tags = _add_membrane(points, triangles, corners, chains)
        volume_tags, face_tags = _add_box(box, corner_tags, curves, membrane)
        gmsh.model.geo.synchronize()
        for tag in FACET_TAGS:
            gmsh.model.addPhysicalGroup(2, [f for f, t in face_tags.items() if t == tag], tag)
        for tag in (CELL, FLUID):
            gmsh.model.addPhysicalGroup(3, [v for v, t in volume_tags.items() if t == tag], tag)
        _set_size_field([membrane], membrane_size, growth, max_size, float(np.ptp(points, axis=0).max()))
        try:
            gmsh.model.mesh.generate(3)
            gmsh.model.mesh.setOrder(order)
            mesh = _extract(volume_tags, face_tags)
        except Exception as error:
            if type(error) is not Exception:  # gmsh's API raises plain Exception; a programming error goes through
                raise
            raise MeshQualityError(f"gmsh failed to mesh the domain: {error}") from error
    finally:
        gmsh.finalize()
    points_out, cells, cell_tags, facets, facet_tags = _membrane_first(points, *mesh)
    shape, curvature = mean_ratio(points_out, cells), jacobian_ratio(points_out, cells)
    check_quality(shape, curvature, min_quality)
    stats = MeshStats(len(points_out), len(cells), float(shape.min()), float(shape.mean()), float(curvature.min()),
                      time.perf_counter() - t0)
    return MeshData(points_out, cells, cell_tags, facets, facet_tags, order, stats)


def _membrane_first(membrane, points, cells, cell_tags, facets, facet_tags):
    """The mesh renumbered so that its first points are the membrane's, in their order (gmsh renumbers the nodes it
    was given while meshing); MeshQualityError when a membrane node is not a mesh point."""
    distance, found = cKDTree(points).query(membrane)
    if distance.max() > 1e-12 * np.abs(membrane).max() or len(np.unique(found)) != len(membrane):
        raise MeshQualityError(f"gmsh moved the membrane's nodes (by up to {distance.max():.3g} um)")
    order = np.concatenate([found, np.setdiff1d(np.arange(len(points)), found)])
    index = np.empty_like(order)
    index[order] = np.arange(len(order))
    return points[order], index[cells], cell_tags, index[facets], facet_tags


def _add_membrane(points, triangles, corners, chains):
    """The discrete membrane: corner points, the three boundary curves and the surface, with their mesh nodes (tag
    i + 1 for point i) and elements. Returns the surface's tag, {plane axis: curve tag}, and the corners' tags."""
    model, mesh = gmsh.model, gmsh.model.mesh
    corner_tags = []
    for c in corners:
        tag = len(corner_tags) + 1
        model.addDiscreteEntity(0, tag)
        model.setCoordinates(tag, *points[c])
        mesh.addNodes(0, tag, [int(c) + 1], points[c].tolist())
        corner_tags.append(tag)
    curves, on_curve = {}, np.zeros(len(points), bool)
    on_curve[corners] = True
    for k, chain in chains.items():
        a, b = _CURVE_ENDS[k]
        tag = k + 1
        model.addDiscreteEntity(1, tag, [corner_tags[a], corner_tags[b]])
        inner = chain[1:-1]
        mesh.addNodes(1, tag, (inner + 1).tolist(), points[inner].ravel().tolist())
        on_curve[inner] = True
        mesh.addElementsByType(tag, 1, [], (np.stack([chain[:-1], chain[1:]], axis=1) + 1).ravel().tolist())
        curves[k] = tag
    surface = 1
    model.addDiscreteEntity(2, surface, [curves[2], curves[0], curves[1]])
    inside = np.flatnonzero(~on_curve)
    mesh.addNodes(2, surface, (inside + 1).tolist(), points[inside].ravel().tolist())
    mesh.addElementsByType(surface, 2, [], (triangles + 1).ravel().tolist())
    return surface, curves, corner_tags


def _add_box(box, corner_tags, curves, membrane):
    """The built-in kernel's box around the discrete membrane: (volume tags {tag: CELL | FLUID}, face tags {tag:
    facet tag})."""
    geo = gmsh.model.geo
    lines = {}

    def line(p, q):  # one line per pair of points, reused (with its sign) by both faces that share it
        if (q, p) in lines:
            return -lines[(q, p)]
        if (p, q) not in lines:
            lines[(p, q)] = geo.addLine(p, q)
        return lines[(p, q)]

    e = np.eye(3)
    origin = geo.addPoint(0.0, 0.0, 0.0)
    far = [geo.addPoint(*(box[k] * e[k])) for k in range(3)]  # (Lx, 0, 0), (0, Ly, 0), (0, 0, Lz)
    edge = {(a, b): geo.addPoint(*(box[a] * e[a] + box[b] * e[b])) for a, b in ((0, 1), (1, 2), (0, 2))}
    top = geo.addPoint(*box)
    faces, cell_faces, fluid_faces = {membrane: MEMBRANE}, [membrane], [membrane]
    for k, (a, b) in _CURVE_ENDS.items():  # the plane x_k = 0 holds the axes a and b and the curve from a to b
        corner = edge[tuple(sorted((a, b)))]
        cell = [line(origin, corner_tags[a]), curves[k], line(corner_tags[b], origin)]
        fluid = [line(corner_tags[a], far[a]), line(far[a], corner), line(corner, far[b]),
                 line(far[b], corner_tags[b]), -curves[k]]
        for loop, side in ((cell, cell_faces), (fluid, fluid_faces)):
            face = geo.addPlaneSurface([geo.addCurveLoop(loop)])
            faces[face] = _SYM_TAG[k]
            side.append(face)
    for k, tag in ((0, OUTER_X), (1, OUTER_Y), (2, TOP)):  # the walls x = Lx, y = Ly, z = Lz
        a, b = (m for m in range(3) if m != k)
        ring = [far[k], edge[tuple(sorted((k, a)))], top, edge[tuple(sorted((k, b)))]]
        face = geo.addPlaneSurface([geo.addCurveLoop([line(ring[i], ring[(i + 1) % 4]) for i in range(4)])])
        faces[face] = tag
        fluid_faces.append(face)
    cell_volume = geo.addVolume([geo.addSurfaceLoop(cell_faces)])
    fluid_volume = geo.addVolume([geo.addSurfaceLoop(fluid_faces)])
    return {cell_volume: CELL, fluid_volume: FLUID}, faces
