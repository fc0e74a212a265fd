"""Control-point external forces q_ext (eq. 34): the optical-tweezers bead load (Section 5.1) and the consistent
projection of a traction sampled at the shell's quadrature points (the electric load of Section 3.2)."""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactQuadrature:
    """Quadrature of the bead contact region on the reference surface: basis rows and measures dGamma."""

    ctrl: np.ndarray
    R: np.ndarray
    measure: np.ndarray
    area: float


def _nodal_sum(n_ctrl, ctrl, values):
    """sum over points q of values[q, a, k] into control point ctrl[q, a]: (3 n_ctrl,)."""
    q = np.stack([np.bincount(ctrl.ravel(), weights=values[..., k].ravel(), minlength=n_ctrl) for k in range(3)],
                 axis=1)
    return q.ravel()


def traction_loads(quad, x_ctrl, f_q):
    """q_I = sum_q R_I(xi_q) f_q a_q w_q (eq. 34) for a traction f_q [Pa] at the quadrature points of the current
    surface x_ctrl ((n_ctrl, 3) or (3 n_ctrl,), um), a = |g_1 x g_2|. Returns (3 n_ctrl,) [pN].

    By partition of unity sum_I q_I equals the quadrature of f over the current surface exactly.
    """
    x_ctrl = np.asarray(x_ctrl, dtype=float).reshape(-1, 3)
    f_q = np.asarray(f_q, dtype=float)
    if f_q.shape != (len(quad.weight), 3):
        raise ValueError(f"f_q must have shape ({len(quad.weight)}, 3), got {f_q.shape}")
    if quad.ctrl.max() >= len(x_ctrl):
        raise ValueError(f"x_ctrl has {len(x_ctrl)} control points, the quadrature needs {quad.ctrl.max() + 1}")
    g = np.einsum("qac,qak->cqk", quad.dR, x_ctrl[quad.ctrl])
    measure = np.linalg.norm(np.cross(g[0], g[1]), axis=1) * quad.weight
    return _nodal_sum(len(x_ctrl), quad.ctrl, quad.R[:, :, None] * (measure[:, None] * f_q)[:, None, :])


def _cell_grid(cells, t_u, t_v):
    """Points u0 + (u1 - u0) t_u[i], v0 + (v1 - v0) t_v[j] of each cell (u0, u1, v0, v1): u, v (n_cells, n_u, n_v)."""
    shape = (len(cells), len(t_u), len(t_v))
    u = cells[:, 0, None, None] + (cells[:, 1] - cells[:, 0])[:, None, None] * t_u[None, :, None]
    v = cells[:, 2, None, None] + (cells[:, 3] - cells[:, 2])[:, None, None] * t_v[None, None, :]
    return np.broadcast_to(u, shape), np.broadcast_to(v, shape)


def _surface_measure(surface, u, v):
    """Basis rows and area elements A = |G_1 x G_2| (eq. 2) at points u, v."""
    ctrl, R, dR, _ = surface.basis(u, v, nders=1)
    G = np.einsum("qac,qak->cqk", dR, surface.control_points.reshape(-1, 3)[ctrl])
    return ctrl, R, np.linalg.norm(np.cross(G[0], G[1]), axis=1)


def _gauss_cells(surface, cells, n_gauss):
    """Gauss rule on every cell: basis rows and measures dGamma, ordered cell by cell (n_gauss^2 points each)."""
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    t, w = 0.5 * (x + 1), 0.5 * w
    u, v = _cell_grid(cells, t, t)
    weight = (cells[:, 1] - cells[:, 0])[:, None, None] * (cells[:, 3] - cells[:, 2])[:, None, None] * np.outer(w, w)
    ctrl, R, A = _surface_measure(surface, u.ravel(), v.ravel())
    return ctrl, R, A * weight.ravel()


def _triangle_fraction(phi):
    """Fraction of each triangle where the linear interpolant of its vertex values phi (n, 3) is negative."""
    negative = phi < 0
    count = negative.sum(axis=1)
    order = np.argsort(np.where(count[:, None] == 1, ~negative, negative), axis=1, kind="stable")
    a, b, c = np.take_along_axis(phi, order, axis=1).T  # a the vertex alone on its side
    with np.errstate(divide="ignore", invalid="ignore"):
        corner = a**2 / ((a - b) * (a - c))
    return np.select([count == 0, count == 1, count == 2, count == 3], [0.0, corner, 1.0 - corner, 1.0])


def _cut_fraction(phi):
    """Parametric area fraction of every sub-cell of the (m, m) sample grids phi (n, m, m) where phi < 0, phi
    linear on the sub-cell's two triangles (exact for a straight boundary, O(h^2) in its position): (n, m-1, m-1)."""
    p00, p10, p01, p11 = phi[:, :-1, :-1], phi[:, 1:, :-1], phi[:, :-1, 1:], phi[:, 1:, 1:]
    lower = _triangle_fraction(np.stack([p00, p10, p11], axis=-1).reshape(-1, 3))
    upper = _triangle_fraction(np.stack([p00, p11, p01], axis=-1).reshape(-1, 3))
    return 0.5 * (lower + upper).reshape(p00.shape)


def _cut_cells(surface, cells, fraction):
    """Midpoint rule on the (m, m) sub-cells of each cut cell, each weighted by its fraction inside the region."""
    m = fraction.shape[1]
    t = (np.arange(m) + 0.5) / m
    u, v = _cell_grid(cells, t, t)
    keep = fraction.ravel() > 0
    weight = ((cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2]))[:, None, None] / m**2 * fraction
    ctrl, R, A = _surface_measure(surface, u.ravel()[keep], v.ravel()[keep])
    return ctrl, R, A * weight.ravel()[keep]


def _candidate_elements(surface, within_box):
    """Knot-span rectangles whose control points' bounding box meets the region: by the convex hull property of
    NURBS (positive weights) no other element can touch it."""
    breaks_u, breaks_v = np.unique(surface.knots[0]), np.unique(surface.knots[1])
    cells = np.array([(u0, u1, v0, v1) for u0, u1 in zip(breaks_u[:-1], breaks_u[1:])
                      for v0, v1 in zip(breaks_v[:-1], breaks_v[1:])])
    ctrl = surface.basis(0.5 * (cells[:, 0] + cells[:, 1]), 0.5 * (cells[:, 2] + cells[:, 3]), nders=0)[0]
    P = surface.control_points.reshape(-1, 3)[ctrl]
    return cells[within_box(P.min(axis=1), P.max(axis=1))]


def tweezers_contact(surface, contact_diameter_um=1.1, resolution_um=None, n_gauss=4, max_depth=30):
    """Quadrature of the bead contact region on the reference octant.

    Contact region: the material points of the reference surface inside the cylinder of diameter D about the z axis,
    x^2 + y^2 <= (D/2)^2, on the bead's side z > z_tip / 2 (z_tip = max z of the surface, at u = v = 1). The
    bound on z keeps out the thin dimple near the cell centre, which the same cylinder also crosses.

    Quadtree in the parameter plane, started on the elements that can meet the region: cells whose (n_gauss + 1)^2
    samples are all inside (outside) and which are smaller than D/4 are integrated (dropped); the others
    are split in four until smaller than resolution_um (default D/100). There the midpoint rule on the sub-cells of
    the sample grid is weighted by each sub-cell's area fraction inside the region, from the piecewise linear
    interpolant of x^2 + y^2 - (D/2)^2: second order in the resolution.
    """
    if not contact_diameter_um > 0:
        raise ValueError(f"contact_diameter_um must be positive, got {contact_diameter_um}")
    resolution_um = contact_diameter_um / 100 if resolution_um is None else resolution_um
    if not resolution_um > 0:
        raise ValueError(f"resolution_um must be positive, got {resolution_um}")
    radius2 = (0.5 * contact_diameter_um) ** 2
    z_cut = 0.5 * surface.evaluate(1.0, 1.0)[0, 2]

    def inside(X):
        return (X[..., 0] ** 2 + X[..., 1] ** 2 <= radius2) & (X[..., 2] > z_cut)

    def within_box(lo, hi):
        nearest = np.clip(0.0, lo[:, :2], hi[:, :2])
        return (np.sum(nearest ** 2, axis=1) <= radius2) & (hi[:, 2] > z_cut)

    cells = _candidate_elements(surface, within_box)
    pieces = []
    for _ in range(max_depth):
        if len(cells) == 0:
            break
        t = np.linspace(0.0, 1.0, n_gauss + 1)
        u, v = _cell_grid(cells, t, t)
        X = surface.evaluate(u.ravel(), v.ravel()).reshape(len(cells), -1, 3)
        flags = inside(X)
        extent = np.linalg.norm(X - X[:, :1], axis=2).max(axis=1)
        small = extent <= 0.25 * contact_diameter_um
        full = small & flags.all(axis=1)
        empty = small & ~flags.any(axis=1)
        finest = ~full & ~empty & (extent <= resolution_um)
        if full.any():
            pieces.append(_gauss_cells(surface, cells[full], n_gauss))
        if finest.any():
            grid = X[finest].reshape(-1, n_gauss + 1, n_gauss + 1, 3)
            fraction = _cut_fraction(grid[..., 0] ** 2 + grid[..., 1] ** 2 - radius2)
            # the circle x^2 + y^2 = (D/2)^2 cuts these cells; z > z_cut holds on all of them near the tip
            fraction *= (grid[:, :1, :1, 2] > z_cut)
            pieces.append(_cut_cells(surface, cells[finest], fraction))
        split = cells[~full & ~empty & ~finest]
        u_mid, v_mid = 0.5 * (split[:, 0] + split[:, 1]), 0.5 * (split[:, 2] + split[:, 3])
        cells = np.concatenate([np.stack([split[:, 0], u_mid, split[:, 2], v_mid], axis=1),
                                np.stack([u_mid, split[:, 1], split[:, 2], v_mid], axis=1),
                                np.stack([split[:, 0], u_mid, v_mid, split[:, 3]], axis=1),
                                np.stack([u_mid, split[:, 1], v_mid, split[:, 3]], axis=1)])
    else:
        raise ValueError(f"max_depth {max_depth} too small to reach resolution_um {resolution_um}")
    ctrl = np.concatenate([p[0] for p in pieces])
    R = np.concatenate([p[1] for p in pieces])
    measure = np.concatenate([p[2] for p in pieces])
    return ContactQuadrature(ctrl, R, measure, float(measure.sum()))


def tweezers_loads(surface, force_pN, contact_diameter_um=1.1, resolution_um=None, contact=None):
    """Consistent nodal forces of the bead pull: a dead load along +z, uniform per reference area on the contact
    region of tweezers_contact, q_I = (F/4) int_c R_I dGamma / int_c dGamma. Returns (3 n_ctrl,) [pN].

    The octant carries F/4, the planes x = 0 and y = 0 splitting the contact; sum_I q_Iz = F/4 exactly by partition
    of unity. A precomputed contact quadrature may be passed to skip the quadtree.
    """
    if not np.isfinite(force_pN):
        raise ValueError(f"force_pN must be finite, got {force_pN}")
    if contact is None:
        contact = tweezers_contact(surface, contact_diameter_um, resolution_um)
    pressure = np.zeros((len(contact.measure), 3))
    pressure[:, 2] = 0.25 * force_pN / contact.area
    return _nodal_sum(surface.n_ctrl, contact.ctrl,
                      contact.R[:, :, None] * (contact.measure[:, None] * pressure)[:, None, :])
