"""The tweezers octant as a polar patch about the bead axis, whose contact edge is a knot line (issue 20).

The cell patch of shell_iga.geometry is polar about the cell's axis x, and the glued bead's contact edge, a circle
about the z axis, is a curve across its parameter plane: the strain jump there is cut by the elements, the solution
is H^(3/2 - eps) on them and the bead displacement converges at rate 1 only (docs/bead_contact.md). Here the pole is
the tip (0, 0, z_tip), where the z axis pierces the membrane: u runs from it to the plane z = 0 (u = 1), v about z
from the plane y = 0 (v = 0) to the plane x = 0 (v = 1), and the contact edge is the knot line u = u_e, of
multiplicity p - 1. The glued membrane's displacement is C1 across the edge (H^2: the bending energy is finite) but
not C2 (its curvature jumps): a C1 knot line is what the solution allows, and on either side it is smooth up to the
edge (a clamped shell on a smooth domain; the symmetry planes are mirrors), so the spline spaces would approximate it
at their full order. The rigid set is exactly the control points of the cap's rows (shell_iga.bead): no band.
Measured, the solution is not regular there: the membrane just outside the glued edge is compressed and collapses
as the edge's spans shrink (p = 3, set 1, 200 pN: smallest area ratio 0.73, 0.33, 0.21 and smallest principal
tension -126, -342, -457 pN/um at 8, 16, 32 outer spans), the traction tip's collapse (docs/graded_knots.md) moved to
the contact's edge, and the bead displacement converges at rate 0.8 only (docs/bead_contact.md). With hinged=True
the knot u_e has multiplicity p (C0): the edge row is glued with the cap, the slope across the edge is free, and the
element-wise bending energy charges nothing for the kink, a hinge along the contact line (tweezers.contact =
'hinged'); the membrane leaves the cap at its own angle and the edge stays stretched, not collapsed
(docs/bead_contact.md section 2c).

The reference map. The Evans-Fung cell is the image of the unit sphere under F(s) = R (a(s_1), s_2, s_3),
a(s_1) = s_1 (c0 + c1 (1 - s_1^2) + c2 (1 - s_1^2)^2) / 2 (eq. 52 with s_1 = cos t, (s_2, s_3) = sin t (cos phi,
sin phi)). On the sphere, polar angle theta from +z and azimuth psi = pi v / 2 from +x; the contact edge
x^2 + y^2 = (D / 2)^2 is theta = theta_e(psi), and theta(u, psi) = pi u / 2 + k(psi) u (1 - u) with
k = (theta_e - pi u_e / 2) / (u_e (1 - u_e)) puts it at u = u_e for every psi. The map is smooth (analytic) on the
closed square, so its least-squares spline fit converges at the spline's full order.

Frames: shell_iga.symmetry is written for a pole on the x axis; its frame (X, Y, Z) is (z, x, y) here (a cyclic
permutation: the normal stays outward).
"""
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from shell_iga.geometry import RBC_RADIUS, RBC_SHAPE
from shell_iga.loads import ContactQuadrature, _gauss_cells
from shell_iga.nurbs import NurbsSurface
from shell_iga.symmetry import symmetry_reduction

# The outer knots' zone over the contact edge (edge_zone_map): its width in u and the fraction of the outer spans on
# it. The glued membrane turns by about 90 degrees within a layer at the edge (measured at 200 pN, set 1: the
# deformed meridian bends over about 0.03 um, sqrt(k_c / T) = 0.045 um at T = 100 pN/um), about 0.005 in u; the zone
# (0.02 in u, 0.1 um) holds it, with 4 spans at 16 outer spans and 8 at 32. Measured at p = 3, 8 and 16 outer spans
# (axial um): zone 14.728, 14.777; uniform spans growing geometrically (ratio 8) 14.686, 14.720, ratio 64 14.722,
# 14.784; breaks (i / m)^2 14.721, 14.772; (i / m)^3 14.788 at 8, and at 16 Newton fails at 75 pN.
EDGE_ZONE = (0.02, 0.25)

# component of the symmetry module's frame (X, Y, Z) that each of (x, y, z) is
_FRAME = np.array([1, 2, 0])


def _a(s1, coefficients):
    c0, c1, c2 = coefficients
    q = 1.0 - s1 ** 2
    return 0.5 * s1 * (c0 + c1 * q + c2 * q ** 2)


def cell_point(theta, psi, R=RBC_RADIUS, coefficients=RBC_SHAPE):
    """The Evans-Fung cell's point F(s) at the sphere point s of polar angle theta from +z, azimuth psi from +x."""
    s1, s2 = np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi)
    return R * np.stack([_a(s1, coefficients), s2, np.cos(theta)], axis=-1)


def edge_angle(psi, contact_diameter_um, R=RBC_RADIUS, coefficients=RBC_SHAPE):
    """theta_e(psi): the smallest polar angle at which x^2 + y^2 = (D / 2)^2 (the contact edge), by bisection."""
    psi = np.atleast_1d(np.asarray(psi, dtype=float))
    delta2 = (0.5 * contact_diameter_um / R) ** 2

    def excess(theta, psi):
        s1, s2 = np.sin(theta) * np.cos(psi), np.sin(theta) * np.sin(psi)
        return _a(s1, coefficients) ** 2 + s2 ** 2 - delta2

    # the first sign change on a grid of 201 angles (psi along the first axis), then bisection to round-off
    grid = np.linspace(0.0, 0.5 * np.pi, 201)
    above = excess(grid, psi[:, None]) >= 0
    if not above.any(axis=1).all():
        raise ValueError(f"contact_diameter_um = {contact_diameter_um}: the cylinder does not leave the cell's "
                         "thickness (no contact edge)")
    first = np.argmax(above, axis=1)
    low, high = grid[first - 1], grid[first]
    for _ in range(52):
        mid = 0.5 * (low + high)
        inside = excess(mid, psi) < 0
        low, high = np.where(inside, mid, low), np.where(inside, high, mid)
    return 0.5 * (low + high)


def edge_knot(contact_diameter_um, R=RBC_RADIUS, coefficients=RBC_SHAPE):
    """u_e: the knot of the contact edge, where theta(u, psi) = pi u / 2 takes the mean of the edge's extreme
    polar angles (so the radial map's correction k(psi) u (1 - u) is as small as it can be)."""
    theta = edge_angle(np.array([0.0, 0.5 * np.pi]), contact_diameter_um, R, coefficients)
    return float(theta.mean() / (0.5 * np.pi))


def bead_axis_map(u, v, contact_diameter_um, R=RBC_RADIUS, coefficients=RBC_SHAPE, u_e=None):
    """The reference point of parameters (u, v) (arrays of one shape): the contact edge is u = u_e = edge_knot(D)."""
    u_e = edge_knot(contact_diameter_um, R, coefficients) if u_e is None else u_e
    psi = 0.5 * np.pi * np.asarray(v, dtype=float)
    flat = np.unique(psi)
    k_flat = (edge_angle(flat, contact_diameter_um, R, coefficients) - 0.5 * np.pi * u_e) / (u_e * (1.0 - u_e))
    k = k_flat[np.searchsorted(flat, psi)]
    if np.any(np.abs(k) >= 0.5 * np.pi):  # theta would not be monotone in u
        raise ValueError(f"contact_diameter_um = {contact_diameter_um}: the edge is too far from a circle of "
                         "latitude for the radial map")
    u = np.asarray(u, dtype=float)
    return cell_point(0.5 * np.pi * u + k * u * (1.0 - u), psi, R, coefficients)


def edge_zone_map(s, width, fraction):
    """The C1 map [0, 1] -> [0, 1] of the outer knots: linear on [0, fraction] onto [0, width] (equal spans over
    the edge's boundary layer), then quadratic to 1 with a continuous slope (spans growing linearly away from it)."""
    slope = width / fraction
    curve = (1.0 - width - slope * (1.0 - fraction)) / (1.0 - fraction) ** 2
    if not (0.0 < width < 1.0 and 0.0 < fraction < 1.0 and curve >= 0.0):
        raise ValueError(f"zone: width {width} and fraction {fraction} must lie in (0, 1), width <= fraction")
    s = np.asarray(s, dtype=float)
    return np.where(s <= fraction, slope * s, width + slope * (s - fraction) + curve * (s - fraction) ** 2)


def bead_axis_knots(degree, n_outer, n_v, u_e, n_cap=None, zone=EDGE_ZONE, hinged=False):
    """Knot vectors (u, v): n_cap equal spans on the cap [0, u_e], the knot u_e of multiplicity p - 1 (C1 across the
    edge: the glued membrane clamped) or p when hinged (C0: free to turn about the edge), n_outer spans on [u_e, 1]
    at the breaks u_e + (1 - u_e) phi(i / n_outer) of the one C1 map phi = edge_zone_map(., zone) (uniform for zone
    None), so h = 1 / n_outer is a true refinement parameter and the levels m, 2m are nested; n_v equal spans in v."""
    p = int(degree)
    multiplicity = p if hinged else p - 1
    n_cap = cap_spans(n_outer) if n_cap is None else n_cap
    for name, value, least in (("n_outer", n_outer, 1), ("n_v", n_v, 1), ("n_cap", n_cap, 1)):
        if int(value) != value or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value}")
    s = np.linspace(0.0, 1.0, int(n_outer) + 1)
    phi = s if zone is None else edge_zone_map(s, zone[0] / (1.0 - u_e), zone[1])
    cap = np.linspace(0.0, u_e, int(n_cap) + 1)
    u = np.concatenate([np.zeros(p + 1), cap[1:-1], np.full(multiplicity, u_e), u_e + (1.0 - u_e) * phi[1:-1],
                        np.ones(p + 1)])
    v = np.concatenate([np.zeros(p + 1), np.linspace(0.0, 1.0, int(n_v) + 1)[1:-1], np.ones(p + 1)])
    return u, v


def bead_axis_symmetry(n_u, n_v, control_points=None):
    """shell_iga.symmetry.symmetry_reduction for the pole on z: its rows permuted from the frame (X, Y, Z) = (z, x, y)
    (the pole's C1 ring moves affinely in x and y; its z moves with the pole's)."""
    frame = None if control_points is None else np.asarray(control_points, dtype=float)[..., [2, 0, 1]]
    T = symmetry_reduction(n_u, n_v, frame).tocsr()
    order = (3 * np.arange(n_u * n_v)[:, None] + _FRAME).ravel()
    return T[order]


def cap_spans(n_outer):
    """Knot spans on the cap [0, u_e], in proportion to the outer ones (h = 1 / n_outer refines the whole patch):
    the cap is rigid, its spans carry only the geometry's fit (p = 3, 32 outer spans: fit error 7.7e-5 um with one
    cap span, 9.3e-6 with two, the outer spans' own)."""
    return max(1, -(-int(n_outer) // 8))


def bead_axis_octant(degree, n_outer, n_v, contact_diameter_um=1.1, n_cap=None, zone=EDGE_ZONE, R=RBC_RADIUS,
                     coefficients=RBC_SHAPE, n_samples=None, hinged=False, target=None):
    """The Evans-Fung octant as a B-spline patch polar about the bead axis z, its contact edge the knot line u_e
    (C1, or C0 when hinged: bead_axis_knots).

    The control net is the least-squares fit (Gauss samples, weighted as the parametric L2 norm) of bead_axis_map
    within the nets the symmetry reduction admits (bead_axis_symmetry without the pole's ring: the planes x, y, z = 0
    and the tangent planes perpendicular to them, the pole on z with its tangent plane horizontal), the pole at the
    tip (0, 0, R) exactly. target: a map (u, v) -> points fitted instead of bead_axis_map (a coarser net's
    evaluate: the finer nets of the family contain its space, and a refinement on one fixed reference surface isolates
    the mechanics' error from the fit's). Returns
    (surface, u_e, fit_error): fit_error the largest distance [um] between fitted and exact points of the same
    parameters, on a grid 8 times finer than the knots (an upper bound of the geometric distance)."""
    p = int(degree)
    if p < 2:
        raise ValueError(f"degree must be an integer >= 2 (the shell needs C1 continuity), got {degree}")
    u_e = edge_knot(contact_diameter_um, R, coefficients)
    knots = bead_axis_knots(p, n_outer, n_v, u_e, n_cap, zone, hinged)
    shape = (len(knots[0]) - p - 1, len(knots[1]) - p - 1)
    patch = NurbsSurface((p, p), knots, np.zeros(shape + (3,)), np.ones(shape))
    x, w = np.polynomial.legendre.leggauss(n_samples or p + 2)
    t, w = 0.5 * (x + 1.0), 0.5 * w

    def samples(breaks, t):
        return (breaks[:-1, None] + np.diff(breaks)[:, None] * t[None, :]).ravel()

    bu, bv = np.unique(knots[0]), np.unique(knots[1])
    su, sv = samples(bu, t), samples(bv, t)
    weight = np.outer((np.diff(bu)[:, None] * w).ravel(), (np.diff(bv)[:, None] * w).ravel()).ravel()
    U, V = (g.ravel() for g in np.meshgrid(su, sv, indexing="ij"))
    ctrl, Rb = patch.basis(U, V, nders=0)[:2]
    rows = np.repeat(np.arange(len(U)), ctrl.shape[1])
    B = sp.csr_matrix(((Rb * np.sqrt(weight)[:, None]).ravel(), (rows, ctrl.ravel())), shape=(len(U), patch.n_ctrl))
    T = bead_axis_symmetry(*shape).tocsc()
    A = (sp.kron(B, sp.eye(3), format="csr") @ T).tocsc()
    exact = target or (lambda U, V: bead_axis_map(U, V, contact_diameter_um, R, coefficients, u_e))
    rhs = (exact(U, V) * np.sqrt(weight)[:, None]).ravel()
    # the tip, the pole, exactly at z = R (the pole's z and its ring's are one reduced column): the axial diameter
    # is 2 (R + w) on every net
    tip = T[2].indices[0]
    free = np.delete(np.arange(T.shape[1]), tip)
    reduced = np.empty(T.shape[1])
    reduced[tip] = R
    rhs = rhs - A[:, tip].toarray().ravel() * R
    A_free = A[:, free]
    reduced[free] = spla.spsolve((A_free.T @ A_free).tocsc(), A_free.T @ rhs)
    surface = patch.with_control_points((T @ reduced).reshape(shape + (3,)))
    cu, cv = (np.linspace(0.0, 1.0, 8 * (len(b) - 1) + 1) for b in (bu, bv))
    cu = np.unique(np.concatenate([cu, samples(bu, np.linspace(0, 1, 9))]))
    cv = np.unique(np.concatenate([cv, samples(bv, np.linspace(0, 1, 9))]))
    U, V = (g.ravel() for g in np.meshgrid(cu, cv, indexing="ij"))
    error = np.linalg.norm(surface.evaluate(U, V) - bead_axis_map(U, V, contact_diameter_um, R, coefficients, u_e), axis=1)
    return surface, u_e, float(error.max())


def cap_contact(surface, u_e, n_gauss=4):
    """The contact region of a bead-axis patch, u <= u_e (all of its elements, no cut cell): Gauss quadrature."""
    bu, bv = np.unique(surface.knots[0]), np.unique(surface.knots[1])
    cap = bu[bu <= u_e * (1 + 1e-12)]
    cells = np.array([(u0, u1, v0, v1) for u0, u1 in zip(cap[:-1], cap[1:]) for v0, v1 in zip(bv[:-1], bv[1:])])
    ctrl, R, measure = _gauss_cells(surface, cells, n_gauss)
    return ContactQuadrature(ctrl, R, measure, float(measure.sum()))
