"""The glued rigid bead of the optical tweezers (Section 5.1 with the bead as a body): the membrane's material points
in the contact region move with the bead, by one displacement w along z per octant, which carries the force F / 4.

Enforcement: an exact reduction of the control net. The surface displacement is u(xi) = sum_I R_I(xi) u_I (eq. 30);
on the contact region C it equals (0, 0, w) at every point if and only if u_I = (0, 0, w) for every control point
I whose function R_I is non-zero somewhere on C (partition of unity for "if", the local linear independence of the
active B-splines of an element for "only if"). So the constraint holds on the surface itself, not at a set of points
or in a weak sense, and no multiplier space has to be chosen: the reduction u = T_rigid a is again linear,
the energy stays W_int(X + T_rigid a) - F/4 w, and its tangent is T_rigid^T K T_rigid (Newton stays quadratic).

Its price: the discrete rigid region is the union Omega_h of the supports of those R_I, C plus a band of at most p
knot spans beyond the contact edge. Omega_h shrinks onto C under refinement (monotonically on nested knots, where
the constrained spaces grow), so the bead displacement, the bead's work F w per octant, converges as the energy
error does: the strain jumps across the edge of a glued contact, a curve that a tensor-product knot net cannot
follow, the solution is H^(3/2 - eps) there, the energy error h^(2 (1/2)) = h and the band's error O(h) too.
"""
import numpy as np
import scipy.sparse as sp

from shell_iga.bead_patch import bead_axis_symmetry, cap_contact
from shell_iga.loads import tweezers_contact, tweezers_loads
from shell_iga.model import ShellModel
from shell_iga.symmetry import symmetry_reduction


def rigid_control_points(contact):
    """Control points whose functions are non-zero on the contact region: those active at its quadrature points
    (every element meeting C carries some; B-splines are positive inside their support)."""
    return np.unique(contact.ctrl[contact.R > 0])


def rigid_reduction(T, rigid):
    """T_rigid = T M: the symmetry reduction T (3 n_ctrl, n_red) with the dofs of the control points `rigid` moved
    as one body along z: their x and y components (and every dof tied to them) held at zero, their z components
    (and every dof tied to them) one column, the bead displacement w, the last one. Returns (T_rigid, w_index)."""
    T = sp.csr_matrix(T)
    dofs = 3 * np.asarray(rigid)[:, None] + np.arange(3)
    columns_of = T[dofs.ravel()].tocoo()
    component = dofs.ravel()[columns_of.row] % 3
    held = np.unique(columns_of.col[component < 2])
    bead = np.unique(columns_of.col[component == 2])
    if np.intersect1d(held, bead).size:
        raise ValueError("a reduced dof ties a rigid point's z to another's x or y")
    T_csc = T.tocsc()
    weights = T_csc[:, bead].data
    if not np.allclose(weights, 1.0):  # the pole ring's affine columns: the cap never reaches the pole
        raise PoleRingError("the contact region reaches a weighted (pole ring) dof")
    keep = np.setdiff1d(np.arange(T.shape[1]), np.concatenate([held, bead]))
    n_new = keep.size + 1
    M = sp.csr_matrix((np.ones(keep.size + bead.size), (np.concatenate([keep, bead]),
                                                       np.concatenate([np.arange(keep.size),
                                                                       np.full(bead.size, n_new - 1)]))),
                      shape=(T.shape[1], n_new))
    return (T @ M).tocsr(), n_new - 1


class PoleRingError(ValueError):
    """The glued set reaches the pole ring's weighted (affine, C1) dofs: too few knot spans for the contact."""


class RigidBeadModel(ShellModel):
    """The tweezers octant with the glued rigid bead: ShellModel on the reduction T_rigid, the load F along the bead
    dof (the octant's F / 4 is the traction pattern's total, which lies on the rigid dofs only)."""

    def __init__(self, surface, params, terms, contact, n_gauss=None, symmetry=symmetry_reduction):
        super().__init__(surface, params, terms, None, n_gauss, symmetry)
        self.contact = contact
        self.rigid = rigid_control_points(contact)
        self.T, self.bead_dof = rigid_reduction(self.T, self.rigid)
        self.T_t = self.T.T.tocsr()
        self.n_dof = self.T.shape[1]
        self._set_load_pattern(tweezers_loads(surface, 1.0, contact=contact))
        self._bead_rows = np.flatnonzero(self.T.tocsc()[:, self.bead_dof].toarray().ravel())

    def bead_displacement(self, a):
        """w [um]: the z displacement of every material point of the contact region."""
        return float(self._check(a)[self.bead_dof])

    def contact_reactions(self, a):
        """The forces the bead exerts on the membrane at equilibrium, per control point of the rigid set: the internal
        forces q_int of the constrained dofs (n_rigid, 3) [pN]. At equilibrium their z components sum to F / 4 minus
        the bead dof's residual; the x and y components are the bead holding the membrane against its necking."""
        q_int = self._internal(a, False)[0].reshape(-1, 3)
        return q_int[self.rigid]

    def reaction_resultant(self, a):
        """sum of the z reactions over every dof that moves with the bead [pN] (the octant's share)."""
        return float(self._internal(a, False)[0][self._bead_rows].sum())


def rigid_bead_model(surface, params, terms, contact_diameter_um=1.1, n_gauss=None):
    """RigidBeadModel on the contact region of shell_iga.loads.tweezers_contact."""
    return RigidBeadModel(surface, params, terms, tweezers_contact(surface, contact_diameter_um), n_gauss)


def bead_axis_bead_model(surface, params, terms, u_e, n_gauss=None):
    """RigidBeadModel on a patch polar about the bead axis (shell_iga.bead_patch): the contact region is the cap
    u <= u_e, its edge a knot line, and the rigid set the cap's rows of control points."""
    return RigidBeadModel(surface, params, terms, cap_contact(surface, u_e), n_gauss, bead_axis_symmetry)


def edge_measures(model, a, u_e, width=0.02, per_span=8, n_v=41):
    """The membrane just outside the contact edge of a bead-axis model: the smallest area ratio a / A on the strip
    u_e < u <= u_e + width (the edge zone of shell_iga.bead_patch.EDGE_ZONE; per_span points in each knot span of it,
    n_v about z), where the clamped edge collapses (docs/bead_contact.md), and the largest angle [degrees] between the
    deformed meridian tangents x_u on either side of the edge: 0 when clamped (C1), the hinge's turn when hinged."""
    breaks = np.unique(model.surface.knots[0])
    strip = breaks[(breaks > u_e) & (breaks <= u_e + width * (1 + 1e-12))]
    # no break in the strip (a coarse net: 7 x 7 at p = 2 has spans of 0.1 beyond the edge): the strip is one span
    spans = np.concatenate([[u_e], strip if strip.size else [u_e + width]])
    t = (np.arange(per_span) + 0.5) / per_span
    u = (spans[:-1, None] + np.diff(spans)[:, None] * t).ravel()
    U, V = (g.ravel() for g in np.meshgrid(u, np.linspace(0.0, 1.0, n_v), indexing="ij"))
    current = model.current_surface(a)

    def area(surface, u, v):
        _, xu, xv = surface.derivatives(u, v)[:3]
        return np.linalg.norm(np.cross(xu, xv), axis=1)

    ratio = area(current, U, V) / area(model.surface, U, V)
    v = np.linspace(0.0, 1.0, n_v)
    inside, outside = (current.derivatives(np.full(n_v, u), v)[1] for u in (u_e * (1 - 1e-13), u_e * (1 + 1e-13)))
    cosine = np.einsum("nk,nk->n", inside, outside) / (np.linalg.norm(inside, axis=1) * np.linalg.norm(outside, axis=1))
    return {"edge_min_area_ratio": float(ratio.min()),
            "edge_kink_deg": float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))).max())}
