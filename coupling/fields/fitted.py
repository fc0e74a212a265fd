"""What the IGA field (coupling.fields.iga.IgaFieldSolver) needs to know of the shell's membrane, for either shell:
its NURBS patch (the membrane face of the field's volumetric patches), the parameters (u, v) where the tractions
are sampled, and the samples' points, normals and current areas. The fixed point hands the solver the shell's
`current_surface` (a NurbsSurface, or the triangle shell's nodes (n, 3)) and never asks which it has.

PatchMembrane: the IGA shell; its patch is the surface, the samples its Gauss points.
FittedMembrane: the triangle shell (shell_fem); its patch is a least-squares NURBS fit of the current nodes in the
symmetry-reduced space of the IGA shell (docs/fem_shell.md section 6), the samples the triangles' centroids at
their reference (u, v), integrated on the triangles (shell_iga.loads.traction_loads on the BST quadrature).
"""
from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from coupling.model import membrane_patch
from coupling.scene import typed
from shell_fem.mesh import octant_mesh
from shell_iga.geometry import rbc_octant, sphere_octant
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.nurbs import closest_parameters
from shell_iga.symmetry import symmetry_reduction

# Largest condition number of the fit's matrix A T (nodes x reduced control dofs) the net may have. Measured on the
# Evans-Fung octant (p = 3, uniform): n = 32 nodes: 21, 27, 47, 4474 and 1e16 for 8, 10, 12, 16 and 24 control
# points per direction; n = 16: 27, 119, 3.4e5 for 8, 10, 12. A cubic net needs about three nodes across each of its
# spans, more near the collapsed pole, where the chart packs a row of control points into one node's distance.
FIT_CONDITION = 100.0


def triangle_samples(x, triangles):
    """(centroids, outward unit normals, areas) of the flat triangles of the nodes x (n, 3): the BST's one point,
    the normal of its triangle and the current area a w (the measure traction_loads gives the triangle)."""
    P = np.asarray(x)[triangles]
    normal = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    twice_area = np.linalg.norm(normal, axis=1)
    return P.mean(axis=1), normal / twice_area[:, None], 0.5 * twice_area


def basis_matrix(patch, uv):
    """Sparse (n, n_ctrl): the patch's rational basis at the parameters uv (n, 2)."""
    ctrl, R, _, _ = patch.basis(uv[:, 0], uv[:, 1], nders=0)
    return sp.csr_matrix((R.ravel(), ctrl.ravel(), np.arange(0, ctrl.size + 1, ctrl.shape[1])),
                         shape=(len(uv), patch.n_ctrl))


class PatchFit:
    """Least squares of points with fixed parameters into a patch's space, the net kept symmetric and C1 at the
    pole as the IGA shell's (shell_iga.symmetry, u = T b): P = P_ref + T b, b minimising |A T b - (x - X)| with A
    the basis at the points' parameters and X their reference positions. The fit is of the displacement, so the
    reference points give the reference patch exactly; a patch of the space sampled at the parameters is recovered
    exactly once A T has full rank."""

    def __init__(self, reference, uv, X):
        self.reference, self.uv, self.X = reference, np.asarray(uv, float), np.asarray(X, float)
        self.A = basis_matrix(reference, self.uv)
        self.T = symmetry_reduction(*reference.shape, reference.control_points).tocsr()
        self.M = (sp.kron(self.A, sp.eye(3)) @ self.T).tocsr()
        self._lu = splu((self.M.T @ self.M).tocsc())

    @cached_property
    def condition(self) -> float:
        s = np.linalg.svd(self.M.toarray(), compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else np.inf

    def patch(self, x):
        """The fitted NurbsSurface of the points x (n, 3)."""
        b = self._lu.solve(self.M.T @ (np.asarray(x, float) - self.X).ravel())
        P = self.reference.control_points.reshape(-1) + self.T @ b
        return self.reference.with_control_points(P.reshape(self.reference.control_points.shape))

    def residual(self, x, patch) -> float:
        """Largest distance [um] from a point to its parameters' point of the fitted patch."""
        return float(np.linalg.norm(self.A @ patch.control_points.reshape(-1, 3) - x, axis=1).max())


def octant_net(scene, ctrl_per_dir: int):
    """The scene's reference octant as a uniform NURBS patch of discretization.degree with ctrl_per_dir control
    points per direction (shell_iga.geometry), as the IGA shell's scene would make it."""
    s = typed(scene)
    g, p = s.geometry, s.discretization.degree
    if g.shape == "sphere":
        return sphere_octant(g.radius_um, p, ctrl_per_dir)
    return rbc_octant(p, ctrl_per_dir, R=g.radius_um)[0]


def fit_for_nodes(scene, X, most: int):
    """The PatchFit of the nodes X on the finest net (at most `most` control points per direction) whose matrix
    has a condition number within FIT_CONDITION; its (u, v) are the nodes' closest parameters on that net."""
    p = typed(scene).discretization.degree
    best = None
    for m in range(p + 1, most + 1):
        reference = octant_net(scene, m)
        fit = PatchFit(reference, closest_parameters(reference, X), X)
        if fit.condition > FIT_CONDITION:
            break
        best = fit
    if best is None:
        raise ValueError(f"no NURBS net of degree {p} fits the {len(X)} shell nodes within condition "
                         f"{FIT_CONDITION:g}")
    return best


class PatchMembrane:
    """The IGA shell: its current surface is the field's membrane patch, sampled at the shell's Gauss points."""

    def __init__(self, scene, quad):
        self.quad = quad
        self.reference = membrane_patch(scene)[0]
        self.uv = quad.uv

    def patch(self, surface):
        return surface

    def samples(self, surface, points):
        """(points, normals, a w) of the shell's Gauss points; `points` are the field's at uv, which must be they."""
        s = current_state(self.quad, surface.control_points.reshape(-1, 3))
        if np.abs(points - s[:, 0]).max() > 1e-9:
            raise RuntimeError("IGA traction points differ from the shell's quadrature points")
        normals, a = normal_and_area(s)
        return s[:, 0], normals, a * self.quad.weight

    def fit_residual(self, surface, patch):
        return 0.0

    def describe(self, stats) -> dict:
        return {}


class FittedMembrane:
    """The triangle shell: the current nodes (n, 3) fitted by a NURBS patch (PatchFit) on the finest uniform net of
    the scene's degree, at most discretization.ctrl_per_dir per direction, that the nodes determine
    (FIT_CONDITION); the tractions at the triangles' centroids, sampled at the centroids' reference (u, v) on it."""

    def __init__(self, scene, quad):
        s = typed(scene)
        g, d = s.geometry, s.discretization
        mesh = octant_mesh(d.fem_elements_per_edge, g.shape, g.radius_um, d.fem_tip_grading)
        self.triangles = np.asarray(quad.ctrl[:, :3])  # the BST's patch starts with the triangle's own vertices
        self.fit = fit_for_nodes(s, mesh.X, d.ctrl_per_dir)
        self.reference = self.fit.reference
        self.uv = closest_parameters(self.reference, triangle_samples(mesh.X, self.triangles)[0])

    def patch(self, surface):
        return self.fit.patch(surface)

    def samples(self, surface, points):
        return triangle_samples(surface, self.triangles)

    def fit_residual(self, surface, patch):
        return self.fit.residual(surface, patch)

    def describe(self, stats) -> dict:
        """results.json `field`: the fit's net, its condition and the last fit's largest node distance."""
        return {"membrane_fit_ctrl_per_dir": int(self.reference.shape[0]),
                "membrane_fit_condition": self.fit.condition, "membrane_fit_um": stats["membrane_fit_um"]}
