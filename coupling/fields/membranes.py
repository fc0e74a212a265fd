"""What the FEM field (coupling.fields.fem.FieldSolver) needs to know of the shell's membrane, for either shell: how
to mesh the domain around it, where its mesh nodes sit on it as it moves, and where the shell's quadrature points
lie in the field mesh. The fixed point hands the solver the shell's `current_surface` (a NurbsSurface, or the
triangle shell's nodes (n, 3)) and never asks which it has.

NurbsMembrane: the IGA shell; the field mesh is gmsh OCC's of the exact NURBS patch, its membrane nodes carry their
(u, v), the quadrature points are anchored by theirs (meshes.anchors).
TriangleMembrane: the triangle shell (shell_fem); the field mesh's membrane facets are the shell's triangles
(meshes.triangulated), a membrane node is a shell node or the midpoint of a shell edge, and the shell's one point
per triangle (its centroid, shell_fem.element) lies in that triangle's facet at barycentric (1/3, 1/3, 1/3).
"""
from __future__ import annotations

import numpy as np

from meshes.anchors import anchor, facet_cells
from meshes.domain import MEMBRANE, build_octant_domain
from meshes.rows import match_rows
from meshes.triangulated import build_triangulated_domain
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.nurbs import closest_parameters, points_and_normals


class NurbsMembrane:
    """The IGA shell's membrane patch: the parameters of a mesh node are its (u, v)."""

    def __init__(self, quad):
        self.quad = quad

    def control_points(self, surface) -> np.ndarray:
        return np.asarray(surface.control_points)

    def with_points(self, surface, control_points):
        return surface.with_control_points(control_points)

    def build(self, surface, **mesh_args):
        def project(control_points, x):  # the mid-edge nodes' closest points (meshes.second_order)
            patch = surface.with_control_points(control_points)
            uv = closest_parameters(patch, x)
            return patch.evaluate(uv[:, 0], uv[:, 1]), uv

        return build_octant_domain(surface, project=project, **mesh_args)

    def parameters(self, surface, mesh, nodes) -> np.ndarray:
        return closest_parameters(surface, mesh.points[nodes])

    def targets(self, surface, parameters) -> np.ndarray:
        return surface.evaluate(parameters[:, 0], parameters[:, 1])

    def quadrature_points(self, surface):
        """(points, outward unit normals, current area a w) of the shell's quadrature points on surface."""
        s = current_state(self.quad, surface.control_points.reshape(-1, 3))
        normals, a = normal_and_area(s)
        return s[:, 0], normals, a * self.quad.weight

    def quadrature_anchors(self, mesh, nodes, parameters):
        return self.anchors(mesh, nodes, parameters, self.quad.uv)

    def anchors(self, mesh, nodes, parameters, uv):
        a = anchor(mesh, nodes, parameters, uv)
        return tuple(zip(a.corners, a.barycentric))

    def sample_points(self, surface, uv):
        return points_and_normals(surface, uv[:, 0], uv[:, 1])


class TriangleMembrane:
    """The triangle shell's membrane, its current nodes (n, 3) the surface: the parameters of a mesh node are the
    two shell nodes it is the midpoint of (a vertex: its own node twice). It has no parameter grid, so no
    `anchors` / `sample_points` for FieldSolver.sample (the coupled run's surfaces take no field samples)."""

    def __init__(self, quad):
        self.quad = quad
        self.triangles = np.asarray(quad.ctrl[:, :3])  # the BST's patch starts with the triangle's own vertices

    def control_points(self, surface) -> np.ndarray:
        return np.asarray(surface)

    def with_points(self, surface, control_points):
        return np.asarray(control_points)

    def build(self, surface, **mesh_args):
        return build_triangulated_domain(surface, self.triangles, **mesh_args)

    def parameters(self, surface, mesh, nodes) -> np.ndarray:
        """(m, 2) shell nodes of each membrane node: the first points of a triangulated mesh are the shell's nodes,
        the others on the membrane are mid-edge nodes of its facets (order 2)."""
        n = len(surface)
        facets = mesh.facets[mesh.facet_tags == MEMBRANE]
        ends = np.repeat(np.arange(len(mesh.points))[:, None], 2, axis=1)
        if facets.shape[1] == 6:
            for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
                ends[facets[:, 3 + k]] = facets[:, [i, j]]
        ends = ends[nodes]
        if ends.max() >= n:
            raise ValueError("a membrane node of the field mesh is neither a shell node nor a shell edge's midpoint")
        return ends

    def targets(self, surface, parameters) -> np.ndarray:
        x = np.asarray(surface)
        return 0.5 * (x[parameters[:, 0]] + x[parameters[:, 1]])

    def quadrature_points(self, surface):
        """The centroids, unit normals and current areas of the triangles: the BST's point, the normal of its flat
        triangle and a w (shell_iga.loads.traction_loads's measure on that quadrature)."""
        P = np.asarray(surface)[self.triangles]
        normal = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
        twice_area = np.linalg.norm(normal, axis=1)
        return P.mean(axis=1), normal / twice_area[:, None], 0.5 * twice_area

    def quadrature_anchors(self, mesh, nodes, parameters):
        """Per side (corners, barycentric): each triangle's centroid in the cells on either side of its facet."""
        facets = mesh.facets[mesh.facet_tags == MEMBRANE][:, :3]
        hit, row = match_rows(np.sort(self.triangles, axis=1), np.sort(facets, axis=1))
        if len(hit) != len(self.triangles):
            raise ValueError("a shell triangle is not a membrane facet of the field mesh")
        facets = facets[row]
        cells = facet_cells(mesh, facets)  # (m, 2)
        sides = []
        for s in range(2):
            corners = mesh.cells[cells[:, s], :4]
            on_facet = (corners[:, :, None] == facets[:, None, :]).any(axis=2)
            sides.append((corners, on_facet / 3.0))
        return tuple(sides)
