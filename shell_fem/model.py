"""The symmetry-reduced octant of the triangle shell: shell_iga's ShellModel (energy, residual eq. 33, tangent A.1,
Newton interface) on the basic-shell-triangle quadrature of shell_fem.element, the tweezers load (Section 5.1) as
consistent nodal forces of the linear triangles, and a follower pressure for the sphere test."""
import numpy as np
import scipy.sparse as sp

from shell_iga.assembly import TERMS, ShellEnergy, Tangent
from shell_iga.model import Diameters, ShellModel
from shell_fem.element import bst_quadrature, meridian_directions
from shell_fem.mesh import octant_mesh, surface_map


def symmetry_reduction(mesh):
    """T (3 (n_nodes + n_ghost), n_red), one entry per row: u = T a. On the plane x_k = 0 (lattice label k zero)
    the node's k-th displacement is held; a ghost moves as the mirror image of its node (sign -1 on the plane's
    normal component). A closed mesh (no ghosts) is left free."""
    n = mesh.n_nodes
    free = (mesh.lattice != 0).ravel() if len(mesh.ghost_of) else np.ones(3 * n, dtype=bool)
    column = np.full(3 * n, -1)
    column[free] = np.arange(free.sum())
    rows, cols, vals = [np.flatnonzero(free)], [column[free]], [np.ones(free.sum())]
    g = np.arange(len(mesh.ghost_of))
    ghost_dofs = 3 * (n + g[:, None]) + np.arange(3)
    source = column[3 * mesh.ghost_of[:, None] + np.arange(3)]
    sign = np.where(np.arange(3)[None, :] == mesh.ghost_plane[:, None], -1.0, 1.0)
    keep = source >= 0
    rows.append(ghost_dofs[keep]), cols.append(source[keep]), vals.append(sign[keep])
    n_all = 3 * (n + len(g))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n_all, int(free.sum())))


class FemShellModel(ShellModel):
    """ShellModel on a TriangleMesh: the octant (copies = 8, symmetry planes, mirrored ghosts) or a closed mesh
    (copies = 1, no constraint). load_pattern: nodal forces (3 n_nodes,) per unit load."""

    def __init__(self, mesh, shape, radius, params, terms=TERMS, load_pattern=None):
        self.mesh = mesh
        self.shape, self.radius = shape, radius
        X_all = mesh.with_ghosts(mesh.X)
        centroids = mesh.X[mesh.triangles].mean(axis=1)
        self.quad = bst_quadrature(X_all, mesh.patches, meridian_directions(centroids, surface_map(shape, radius)))
        self.X = X_all.ravel()
        copies = 8 if len(mesh.ghost_of) else 1
        self.shell = ShellEnergy(self.quad, self.X, params, terms, copies=copies)
        self.copies = copies
        self.T = symmetry_reduction(mesh)
        self.T_t = self.T.T.tocsr()
        self.n_dof = self.T.shape[1]
        self._cache = (None, None)
        self._reduced_pattern = None
        self.load_pattern = None
        self.reduced_load = None
        self._set_load_pattern(load_pattern)

    def _set_load_pattern(self, load_pattern):
        """Nodal forces over the nodes (3 n_nodes,) or over the nodes and the ghosts (3 (n_nodes + n_ghost),), as
        shell_iga.loads.traction_loads gives them on the BST quadrature (zero on the ghosts, whose R vanish)."""
        n, n_all = 3 * self.mesh.n_nodes, self.T.shape[0]
        q = np.zeros(n) if load_pattern is None else np.asarray(load_pattern, dtype=float)
        if q.shape not in ((n,), (n_all,)):
            raise ValueError(f"load_pattern must have shape ({n},) or ({n_all},), got {q.shape}")
        self.load_pattern = q
        self.reduced_load = self.T_t[:, :len(q)] @ q

    @property
    def surface(self):
        """The reference nodes (n_nodes, 3): the shell's geometry as the surface writers take it."""
        return self.mesh.X

    def current_nodes(self, a):
        """x = X + u of the mesh nodes (without the ghosts), (n_nodes, 3)."""
        return self.current_control_points(a)[:self.mesh.n_nodes]

    def current_surface(self, a):
        """current_nodes: the counterpart of ShellModel.current_surface for coupling.mechanics.run_tweezers."""
        return self.current_nodes(a)

    def lumped_area(self):
        """A third of each triangle's reference area per vertex (n_nodes,)."""
        return np.bincount(self.mesh.triangles.ravel(), weights=np.repeat(self.quad.weight / 3.0, 3),
                           minlength=self.mesh.n_nodes)

    def drag_matrix(self):
        """As ShellModel.drag_matrix, with the lumped area on the nodes (the ghosts are images, not membrane)."""
        T_t = self.T_t[:, :3 * self.mesh.n_nodes]
        return sp.diags(T_t.multiply(T_t) @ np.repeat(self.lumped_area(), 3)).tocsr()

    def diameters(self, a):
        """Whole-cell diameters from the deformed nodes: 2 max z, 2 max y, 2 max x."""
        extent = self.current_nodes(a).max(axis=0)
        return Diameters(axial=2 * extent[2], transverse=2 * extent[1], polar=2 * extent[0])


def octant_model(n, shape, radius, params, terms=TERMS, load_pattern=None):
    """FemShellModel of the octant on the n x n barycentric grid (shell_fem.mesh.octant_mesh)."""
    return FemShellModel(octant_mesh(n, shape, radius), shape, radius, params, terms, load_pattern)


def tweezers_loads(mesh, force_pN, contact_diameter_um=1.1, subdivisions=16):
    """Nodal forces (3 n_nodes,) of the bead pull (Section 5.1, as shell_iga.loads.tweezers_loads): a dead load along
    +z, uniform per reference area on the contact region x^2 + y^2 <= (D/2)^2, z > z_tip / 2, of the reference
    triangulation, q_I = (F/4) int_c N_I dGamma / int_c dGamma with N_I the linear shape functions.

    The region is integrated by the midpoint rule on subdivisions^2 sub-triangles of every triangle near it, a
    sub-triangle counted where its centroid is inside; sum_I q_Iz = F/4 exactly (partition of unity).
    """
    if not np.isfinite(force_pN):
        raise ValueError(f"force_pN must be finite, got {force_pN}")
    if not contact_diameter_um > 0:
        raise ValueError(f"contact_diameter_um must be positive, got {contact_diameter_um}")
    m = int(subdivisions)
    radius2 = (0.5 * contact_diameter_um) ** 2
    P = mesh.X[mesh.triangles]
    z_cut = 0.5 * mesh.X[:, 2].max()
    edge = np.linalg.norm(P - P[:, [1, 2, 0]], axis=2).max(axis=1)
    near = (np.min(np.hypot(P[..., 0], P[..., 1]), axis=1) <= np.sqrt(radius2) + edge) & (P[..., 2].max(axis=1) > z_cut)
    # barycentric centroids of the m^2 sub-triangles
    a, b = (x.ravel() for x in np.meshgrid(np.arange(m), np.arange(m), indexing="ij"))
    up, down = a + b <= m - 1, a + b <= m - 2
    L = np.concatenate([np.stack([a[up] + 1 / 3, b[up] + 1 / 3], 1), np.stack([a[down] + 2 / 3, b[down] + 2 / 3], 1)])
    L = np.column_stack([1 - L.sum(axis=1) / m, L / m])  # (s, 3)
    Pn = P[near]
    x = np.einsum("sv,tvk->tsk", L, Pn)
    inside = (x[..., 0] ** 2 + x[..., 1] ** 2 <= radius2) & (x[..., 2] > z_cut)
    area = 0.5 * np.linalg.norm(np.cross(Pn[:, 1] - Pn[:, 0], Pn[:, 2] - Pn[:, 0]), axis=1)
    weights = (inside * (area[:, None] / m ** 2))[..., None] * L[None]  # (t, s, 3)
    nodal = np.bincount(mesh.triangles[near].ravel(), weights=weights.sum(axis=1).ravel(), minlength=mesh.n_nodes)
    total = weights.sum()
    if not total > 0:
        raise ValueError(f"contact_diameter_um = {contact_diameter_um}: no triangle of the mesh in the contact region")
    q = np.zeros((mesh.n_nodes, 3))
    q[:, 2] = 0.25 * force_pN * nodal / total
    return q.ravel()


def tweezers_model(n, shape, radius, params, terms=TERMS, contact_diameter_um=1.1, tip_grading=1.0):
    """The octant under the bead force F [pN] (the octant carries F / 4), as shell_iga.model.tweezers_model."""
    mesh = octant_mesh(n, shape, radius, tip_grading)
    return FemShellModel(mesh, shape, radius, params, terms, tweezers_loads(mesh, 1.0, contact_diameter_um))


def _skew(v):
    """[v]_x (t, 3, 3) with [v]_x w = v x w."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def triangulation_volume(x, triangles):
    """v = sum_T x_1 . (x_2 x x_3) / 6 (eq. 8 on flat triangles), its gradient (3 n,) and Hessian (sparse)."""
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    x1, x2, x3 = (x[triangles[:, k]] for k in range(3))
    v = float(np.einsum("tk,tk->", x1, np.cross(x2, x3))) / 6.0
    g = np.stack([np.cross(x2, x3), np.cross(x3, x1), np.cross(x1, x2)], axis=1) / 6.0  # (t, 3, 3)
    grad = np.stack([np.bincount(triangles.ravel(), weights=g[..., k].ravel(), minlength=len(x))
                     for k in range(3)], axis=1).ravel()
    # d2v / dx_a dx_b = -[x_c]_x / 6 for (a, b, c) cyclic, and its transpose for (b, a)
    H = np.zeros((len(triangles), 3, 3, 3, 3))
    xs = (x1, x2, x3)
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        S = -_skew(xs[c]) / 6.0
        H[:, a, :, b, :] = S
        H[:, b, :, a, :] = np.swapaxes(S, 1, 2)
    dofs = (3 * triangles[:, :, None] + np.arange(3)).reshape(len(triangles), 9)
    rows = np.broadcast_to(dofs[:, :, None], (len(triangles), 9, 9)).ravel()
    cols = np.broadcast_to(dofs[:, None, :], (len(triangles), 9, 9)).ravel()
    hess = sp.csr_matrix((H.reshape(len(triangles), 9, 9).ravel(), (rows, cols)), shape=(3 * len(x),) * 2)
    return v, grad, hess


class PressureProblem:
    """The model under a follower pressure: W = W_int - load * pressure * v(x) (v of the octant's triangles), in
    the Newton interface of shell_iga.newton."""

    def __init__(self, model, pressure):
        self.model, self.pressure = model, float(pressure)
        self.n_dof = model.n_dof
        n = 3 * model.mesh.n_nodes
        self._T = model.T[:n]
        self._T_t = self._T.T.tocsr()

    def _volume(self, a):
        return triangulation_volume(self.model.current_nodes(a), self.model.mesh.triangles)

    def energy(self, a, load):
        return self.model.energy(a, 0.0) - load * self.pressure * self._volume(a)[0]

    def residual(self, a, load):
        return self.model.residual(a, 0.0) + load * self.pressure * (self._T_t @ self._volume(a)[1])

    def tangent(self, a, load):
        K = self.model.tangent(a, 0.0)
        H = (self._T_t @ self._volume(a)[2] @ self._T).tocsr()
        return Tangent((K.sparse - load * self.pressure * H).tocsr(), K.rank_one)

    def feasible(self, a):
        return self.model.feasible(a)
