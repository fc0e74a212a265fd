"""Polar NURBS octant patches of the Evans-Fung red blood cell (eq. 52, Table 1) and of a sphere, with their area and
enclosed volume (eq. 8).

Frame of docs/architecture.md: u runs along the meridian from the pole on +x (u = 0) to the rim on x = 0 (u = 1),
v along the azimuth phi = pi v / 2 from +y to +z; a point is (f, r cos(phi), r sin(phi)).
"""
import numpy as np
from scipy.spatial import cKDTree

from shell_iga.nurbs import EdgeGrading, NurbsSurface, bspline_basis, k_refine, knot_breaks
from shell_iga.quadrature import gauss_quadrature

# Table 1: axial radius [um] and shape coefficients of the Evans-Fung profile.
RBC_RADIUS = 3.91
RBC_SHAPE = (0.207161, 2.002558, -1.122762)

# (ratio, toward) of shell_iga.nurbs.graded_breaks: equal knot spans
UNIFORM = (1.0, 1)

_QUARTER = (np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), np.array([1.0, np.sqrt(0.5), 1.0]))


def evans_fung_profile(r, R=RBC_RADIUS, c0=RBC_SHAPE[0], c1=RBC_SHAPE[1], c2=RBC_SHAPE[2]):
    """Half-thickness f(r) of the biconcave disc (eq. 52)."""
    rho2 = (np.asarray(r, dtype=float) / R) ** 2
    return 0.5 * R * np.sqrt(np.clip(1.0 - rho2, 0.0, None)) * (c0 + c1 * rho2 + c2 * rho2 ** 2)


def evans_fung_meridian(t, R=RBC_RADIUS, c0=RBC_SHAPE[0], c1=RBC_SHAPE[1], c2=RBC_SHAPE[2]):
    """Meridian (x, r) of eq. 52 with r = R sin(t), t in [0, pi/2]: smooth where f'(r) is singular at the rim."""
    s, c = np.sin(t), np.cos(t)
    return 0.5 * R * c * (c0 + c1 * s ** 2 + c2 * s ** 4), R * s


def _evans_fung_meridian_speed(t, R, c0, c1, c2):
    s, c = np.sin(t), np.cos(t)
    dx = 0.5 * R * (-s * (c0 + c1 * s ** 2 + c2 * s ** 4) + c * (2 * c1 * s * c + 4 * c2 * s ** 3 * c))
    return np.hypot(dx, R * c)


def quarter_circle(degree, n_ctrl, grading=UNIFORM):
    """Exact rational quarter circle (cos, sin) from (1, 0) to (0, 1), k-refined onto the knots graded by
    grading = (ratio, toward) (see shell_iga.nurbs.graded_breaks): knots, points (n, 2), weights (n,)."""
    circle, weights = _QUARTER
    bezier = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    strip = NurbsSurface((2, 1), (bezier, np.array([0.0, 0.0, 1.0, 1.0])),
                         np.stack([np.pad(circle, ((0, 0), (0, 1)))] * 2, axis=1), np.stack([weights] * 2, axis=1))
    strip = k_refine(strip, (degree, 1), (n_ctrl, 2), (grading, UNIFORM))
    points = np.array(strip.control_points[:, 0, :2])
    # The end tangents are exactly vertical and horizontal; clear the roundoff of the refinement so the symmetry
    # planes and the right angles at them hold bit for bit.
    points[[0, 1], 0], points[0, 1] = 1.0, 0.0
    points[[-1, -2], 1], points[-1, 0] = 1.0, 0.0
    return strip.knots[0], points, np.array(strip.weights[:, 0])


def _revolve(degree, knots, meridian_points, meridian_weights, ctrl_per_dir, grading_v):
    """Surface of revolution of a meridian NURBS curve (x_i, r_i, w_i) about x over the exact quarter circle (knots
    graded by grading_v): P_ij = (x_i, r_i c_j, r_i s_j), w_ij = w_i w_j."""
    circle_knots, circle, circle_weights = quarter_circle(degree, ctrl_per_dir, grading_v)
    x, r = meridian_points[:, 0], meridian_points[:, 1]
    points = np.stack([np.broadcast_to(x[:, None], (len(x), len(circle))),
                       r[:, None] * circle[None, :, 0], r[:, None] * circle[None, :, 1]], axis=2)
    weights = meridian_weights[:, None] * circle_weights[None, :]
    return NurbsSurface((degree, degree), (knots, circle_knots), points, weights)


def open_knots(degree, n_ctrl, grading=UNIFORM):
    """Open knot vector of n_ctrl basis functions of the given degree, its spans graded by (ratio, toward)."""
    return np.concatenate([np.zeros(degree), knot_breaks(n_ctrl - degree, grading), np.ones(degree)])


def _fit_meridian(degree, n_ctrl, R, coefficients, n_fit, grading):
    """Constrained least-squares control polygon of the meridian at parameters u = 2 t / pi, on the open knots
    graded by grading = (ratio, toward).

    Fixed: P_0 the pole, P_1 at the pole's x (tangent plane at the pole perpendicular to x), P_{n-1} = (0, R) and
    P_{n-2} at r = R (surface perpendicular to the plane x = 0).
    """
    knots = open_knots(degree, n_ctrl, grading)
    # the same number of samples in every knot span, however short it is
    breaks = np.unique(knots)
    u = np.interp(np.linspace(0.0, len(breaks) - 1, n_fit), np.arange(len(breaks)), breaks)
    span, N = bspline_basis(knots, degree, u, 0)
    A = np.zeros((n_fit, n_ctrl))
    np.put_along_axis(A, span[:, None] - degree + np.arange(degree + 1), N[:, 0], axis=1)
    x_exact, r_exact = evans_fung_meridian(0.5 * np.pi * u, R, *coefficients)
    x_pole = evans_fung_meridian(0.0, R, *coefficients)[0]
    x = np.empty(n_ctrl)
    r = np.empty(n_ctrl)
    x[:2], x[-1] = x_pole, 0.0
    r[0], r[-2:] = 0.0, R
    for values, exact, free in ((x, x_exact, slice(2, n_ctrl - 1)), (r, r_exact, slice(1, n_ctrl - 2))):
        fixed = np.ones(n_ctrl, dtype=bool)
        fixed[free] = False
        rhs = exact - A[:, fixed] @ values[fixed]
        values[free] = np.linalg.lstsq(A[:, free], rhs, rcond=None)[0]
    return knots, np.stack([x, r], axis=1)


def _curve_points(knots, degree, points, u):
    span, N = bspline_basis(knots, degree, u, 0)
    return np.einsum("na,nak->nk", N[:, 0], points[span[:, None] - degree + np.arange(degree + 1)])


def _polyline_distance(points, polyline):
    """Distance from each point to a dense polyline (nearest vertex, then the two segments through it)."""
    nearest = cKDTree(polyline).query(points)[1]
    best = np.full(len(points), np.inf)
    for first in (nearest - 1, nearest):
        a = polyline[np.clip(first, 0, len(polyline) - 2)]
        b = polyline[np.clip(first, 0, len(polyline) - 2) + 1]
        ab = b - a
        s = np.clip(np.einsum("nk,nk->n", points - a, ab) / np.einsum("nk,nk->n", ab, ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - a - s[:, None] * ab, axis=1))
    return best


def rbc_octant(degree, ctrl_per_dir, R=RBC_RADIUS, coefficients=RBC_SHAPE, n_check=10001,
               grading=(UNIFORM, UNIFORM)):
    """Octant of the Evans-Fung cell (R and coefficients c0, c1, c2 of eq. 52) as a polar NURBS patch of the given
    degree with ctrl_per_dir control points per direction, and the fit error of its meridian [um].

    grading: (ratio, toward) per direction u, v (shell_iga.nurbs.graded_breaks). The azimuth is the exact quarter
    circle knot-inserted onto its graded knots; the meridian, which no NURBS represents exactly, is fitted on them.

    The fit error is the Hausdorff distance between the fitted meridian (n_check points) and the exact curve (a four
    times denser polyline), each point measured to the other curve's polyline: exact to the polylines' sag, ~1e-7 um.
    """
    if int(degree) != degree or degree < 2:
        raise ValueError(f"degree must be an integer >= 2 (the shell needs C1 continuity), got {degree}")
    if int(ctrl_per_dir) != ctrl_per_dir or ctrl_per_dir < degree + 1:
        raise ValueError(f"ctrl_per_dir must be an integer >= degree + 1 = {degree + 1}, got {ctrl_per_dir}")
    if R <= 0:
        raise ValueError(f"R must be positive, got {R}")
    # about 50 samples per knot span keep the discrete least squares close to the continuous one
    knots, meridian = _fit_meridian(int(degree), int(ctrl_per_dir), R, coefficients, max(4000, 50 * ctrl_per_dir),
                                    grading[0])
    fitted = _curve_points(knots, int(degree), meridian, np.linspace(0.0, 1.0, n_check))
    exact = np.stack(evans_fung_meridian(np.linspace(0.0, 0.5 * np.pi, 4 * n_check), R, *coefficients), axis=1)
    fit_error = max(_polyline_distance(fitted, exact).max(), _polyline_distance(exact, fitted).max())
    return (_revolve(int(degree), knots, meridian, np.ones(len(meridian)), int(ctrl_per_dir), grading[1]),
            float(fit_error))


def sphere_octant(radius, degree, ctrl_per_dir, grading=(UNIFORM, UNIFORM)):
    """Exact octant of a sphere: rational quarter-circle meridian swept over the quarter circle, k-refined onto the
    knots graded by (ratio, toward) per direction u, v."""
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    # In (x, r) the meridian from the pole (R, 0) to the rim (0, R) has the control polygon of the azimuth circle.
    knots, circle, weights = quarter_circle(degree, ctrl_per_dir, grading[0])
    return _revolve(degree, knots, radius * circle, weights, ctrl_per_dir, grading[1])


def exact_rbc_area_volume(R=RBC_RADIUS, c0=RBC_SHAPE[0], c1=RBC_SHAPE[1], c2=RBC_SHAPE[2]):
    """Full-cell area and volume of the revolved profile (eq. 52) by adaptive 1D quadrature."""
    # Imported here: only the tests ask for this, and scipy.integrate took 0.2-0.3 s of every run's start-up.
    from scipy.integrate import quad

    opts = dict(epsabs=0.0, epsrel=1e-13, limit=500)
    half_area = quad(lambda t: 2 * np.pi * evans_fung_meridian(t, R, c0, c1, c2)[1]
                     * _evans_fung_meridian_speed(t, R, c0, c1, c2), 0.0, 0.5 * np.pi, **opts)[0]
    half_volume = quad(lambda r: 2 * np.pi * r * evans_fung_profile(r, R, c0, c1, c2), 0.0, R, **opts)[0]
    return 2 * half_area, 2 * half_volume


def _normal_and_position(surface, n_gauss):
    quadrature = gauss_quadrature(surface, n_gauss)
    P = surface.control_points.reshape(-1, 3)[quadrature.ctrl]
    X = np.einsum("na,nak->nk", quadrature.R, P)
    G = np.einsum("nac,nak->cnk", quadrature.dR, P)
    return X, np.cross(G[0], G[1]), quadrature.weight


def surface_area(surface, n_gauss=None):
    """Area of the patch, int A d(xi) (eq. 2)."""
    _, normal, weight = _normal_and_position(surface, n_gauss)
    return float(weight @ np.linalg.norm(normal, axis=1))


def enclosed_volume(surface, n_gauss=None):
    """V = 1/3 int X . G3 dGamma (eq. 8) over the patch; the symmetry planes through the origin add nothing."""
    X, normal, weight = _normal_and_position(surface, n_gauss)
    return float(weight @ np.einsum("nk,nk->n", X, normal)) / 3.0


def contact_edge_parameters(contact_diameter_um, R=RBC_RADIUS, coefficients=RBC_SHAPE):
    """(u_e, v_e): where the edge of the bead contact x^2 + y^2 = (D / 2)^2 (shell_iga.loads.tweezers_contact) meets
    the symmetry planes y = 0 (on the meridian v = 1, x = D / 2) and x = 0 (on the rim u = 1, y = D / 2). The
    parameterisation does not depend on the knots: the meridian is fitted at u = 2 t / pi, the rational quarter
    circle's parameter is kept by knot insertion."""
    from scipy.optimize import brentq

    half = 0.5 * contact_diameter_um
    t = np.linspace(0.0, 0.5 * np.pi, 2001)
    x = evans_fung_meridian(t, R, *coefficients)[0]
    thickest = int(np.argmax(x))  # the rim side of the thickest point: x falls monotonically to 0 there
    if not 0.0 < half < min(R, x[thickest]):
        raise ValueError(f"contact_diameter_um must lie in (0, {2 * min(R, x[thickest]):.4g}) (the cell's "
                         f"thickness), got {contact_diameter_um}")
    t_e = brentq(lambda t: evans_fung_meridian(t, R, *coefficients)[0] - half, t[thickest], 0.5 * np.pi,
                 xtol=1e-14)
    w = _QUARTER[1][1]

    def cosine(v):  # the first coordinate of the rational quadratic quarter circle
        b = np.array([(1 - v) ** 2, 2 * v * (1 - v) * w, v ** 2])
        return (b[0] + b[1]) / b.sum()

    v_e = brentq(lambda v: R * cosine(v) - half, 0.0, 1.0, xtol=1e-14)
    return 2.0 * t_e / np.pi, v_e


def contact_grading(contact_diameter_um, ratio, margin=1.0, R=RBC_RADIUS, coefficients=RBC_SHAPE):
    """The u and v knot gradings whose equal spans cover the bead contact's edge (shell_iga.nurbs.EdgeGrading)."""
    u_e, v_e = contact_edge_parameters(contact_diameter_um, R, coefficients)
    return EdgeGrading(u_e, ratio, margin), EdgeGrading(v_e, ratio, margin)
