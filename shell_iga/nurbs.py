"""NURBS surfaces (eq. 29): B-spline basis, rational basis and its derivatives, and exact h-, p- and k-refinement.

Algorithms follow Piegl and Tiller, The NURBS Book (A2.1, A2.3, A5.1), vectorised over evaluation points.
"""
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


def find_span(knots, degree, x):
    """Knot span index of every x (A2.1); x = 1 belongs to the last non-empty span."""
    knots = np.asarray(knots, dtype=float)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    n_basis = len(knots) - degree - 1
    if np.any(x < knots[degree]) or np.any(x > knots[n_basis]):
        raise ValueError(f"x outside the knot range [{knots[degree]}, {knots[n_basis]}]: {x.min()}..{x.max()}")
    span = np.searchsorted(knots, x, side="right") - 1
    return np.clip(span, degree, n_basis - 1)


def bspline_basis(knots, degree, x, nders):
    """Non-zero basis functions N_{span-p+a} and their derivatives up to order nders at every x (A2.3).

    Returns span (n,) and ders (n, nders+1, degree+1) with ders[:, k, a] = d^k N_{span-p+a} / dx^k.
    """
    knots = np.asarray(knots, dtype=float)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    p = degree
    span = find_span(knots, p, x)
    n = x.size
    # ndu holds the basis functions (upper triangle) and the knot differences (lower triangle), as in A2.3
    ndu = np.zeros((n, p + 1, p + 1))
    ndu[:, 0, 0] = 1.0
    left = np.zeros((n, p + 1))
    right = np.zeros((n, p + 1))
    for j in range(1, p + 1):
        left[:, j] = x - knots[span + 1 - j]
        right[:, j] = knots[span + j] - x
        saved = np.zeros(n)
        for r in range(j):
            ndu[:, j, r] = right[:, r + 1] + left[:, j - r]
            temp = ndu[:, r, j - 1] / ndu[:, j, r]
            ndu[:, r, j] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        ndu[:, j, j] = saved
    ders = np.zeros((n, nders + 1, p + 1))
    ders[:, 0, :] = ndu[:, :, p]
    for r in range(p + 1):
        a = np.zeros((2, n, p + 1))
        s1, s2 = 0, 1
        a[0, :, 0] = 1.0
        for k in range(1, nders + 1):
            d = np.zeros(n)
            rk, pk = r - k, p - k
            if r >= k:
                a[s2, :, 0] = a[s1, :, 0] / ndu[:, pk + 1, rk]
                d = a[s2, :, 0] * ndu[:, rk, pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2, :, j] = (a[s1, :, j] - a[s1, :, j - 1]) / ndu[:, pk + 1, rk + j]
                d = d + a[s2, :, j] * ndu[:, rk + j, pk]
            if r <= pk:
                a[s2, :, k] = -a[s1, :, k - 1] / ndu[:, pk + 1, r]
                d = d + a[s2, :, k] * ndu[:, r, pk]
            ders[:, k, r] = d
            s1, s2 = s2, s1
    factor = float(p)
    for k in range(1, nders + 1):
        ders[:, k, :] *= factor
        factor *= p - k
    return span, ders


@dataclass(frozen=True)
class NurbsSurface:
    """Tensor-product NURBS patch; control index I = i * n_v + j, dof 3 * I + k."""

    degree: tuple
    knots: tuple
    control_points: np.ndarray
    weights: np.ndarray

    def __post_init__(self):
        degree = tuple(int(p) for p in self.degree)
        knots = tuple(_readonly(np.asarray(k, dtype=float)) for k in self.knots)
        points = _readonly(np.asarray(self.control_points, dtype=float))
        weights = _readonly(np.asarray(self.weights, dtype=float))
        if len(degree) != 2 or len(knots) != 2 or min(degree) < 1:
            raise ValueError(f"degree must be two integers >= 1, got {self.degree}")
        if points.ndim != 3 or points.shape[2] != 3:
            raise ValueError(f"control_points must have shape (n_u, n_v, 3), got {points.shape}")
        if weights.shape != points.shape[:2]:
            raise ValueError(f"weights shape {weights.shape} does not match control_points {points.shape[:2]}")
        if np.any(weights <= 0):
            raise ValueError(f"weights must be positive, min is {weights.min()}")
        for d in range(2):
            if len(knots[d]) != points.shape[d] + degree[d] + 1 or np.any(np.diff(knots[d]) < 0):
                raise ValueError(f"knots[{d}] must be non-decreasing of length n + p + 1, got {len(knots[d])}")
        object.__setattr__(self, "degree", degree)
        object.__setattr__(self, "knots", knots)
        object.__setattr__(self, "control_points", points)
        object.__setattr__(self, "weights", weights)

    @property
    def shape(self):
        return self.control_points.shape[:2]

    @property
    def n_ctrl(self):
        return self.shape[0] * self.shape[1]

    def with_control_points(self, control_points):
        """Same knots and weights, new control net of shape (n_u, n_v, 3) or (n_ctrl, 3)."""
        control_points = np.asarray(control_points, dtype=float).reshape(self.shape + (3,))
        return NurbsSurface(self.degree, self.knots, control_points, self.weights)

    def basis(self, u, v, nders=2):
        """Rational basis R_I (eq. 29) and its first and second parametric derivatives at points (u, v).

        Returns ctrl (n, n_loc) int, R (n, n_loc), dR (n, n_loc, 2) [u, v], ddR (n, n_loc, 3) [uu, uv, vv];
        derivatives above nders are None.
        """
        if nders not in (0, 1, 2):
            raise ValueError(f"nders must be 0, 1 or 2, got {nders}")
        u = np.atleast_1d(np.asarray(u, dtype=float)).ravel()
        v = np.atleast_1d(np.asarray(v, dtype=float)).ravel()
        if u.shape != v.shape:
            raise ValueError(f"u and v must have the same length, got {u.size} and {v.size}")
        (pu, pv), n_v = self.degree, self.shape[1]
        span_u, Nu = _basis_at_unique(self.knots[0], pu, u, nders)
        span_v, Nv = _basis_at_unique(self.knots[1], pv, v, nders)
        iu = span_u[:, None] - pu + np.arange(pu + 1)
        iv = span_v[:, None] - pv + np.arange(pv + 1)
        ctrl = (iu[:, :, None] * n_v + iv[:, None, :]).reshape(u.size, -1)
        # w N and its derivatives, orders [0, u, v, uu, uv, vv][:n_orders], shape (n, n_loc, n_orders)
        n_orders = (1, 3, 6)[nders]
        ku, kv = np.array([0, 1, 0, 2, 1, 0])[:n_orders], np.array([0, 0, 1, 0, 1, 2])[:n_orders]
        wN = np.einsum("nka,nkb->nabk", Nu[:, ku], Nv[:, kv]).reshape(u.size, -1, n_orders)
        wN *= self.weights.ravel()[ctrl][:, :, None]
        W = wN.sum(axis=1)[:, None, :]
        R = wN[:, :, 0] / W[:, :, 0]
        if nders == 0:
            return ctrl, R, None, None
        # Quotient rule on R W = w N, differentiated once and twice.
        dR = (wN[:, :, 1:3] - R[:, :, None] * W[:, :, 1:3]) / W[:, :, :1]
        if nders == 1:
            return ctrl, R, dR, None
        a, b = np.array([0, 0, 1]), np.array([0, 1, 1])
        ddR = (wN[:, :, 3:] - dR[:, :, a] * W[:, :, 1 + b] - dR[:, :, b] * W[:, :, 1 + a]
               - R[:, :, None] * W[:, :, 3:]) / W[:, :, :1]
        return ctrl, R, dR, ddR

    def evaluate(self, u, v):
        """Surface points x(u, v), shape (n, 3)."""
        ctrl, R, _, _ = self.basis(u, v, nders=0)
        return np.einsum("na,nak->nk", R, self.control_points.reshape(-1, 3)[ctrl])

    def derivatives(self, u, v):
        """x, x_u, x_v, x_uu, x_uv, x_vv at points (u, v), each (n, 3)."""
        ctrl, R, dR, ddR = self.basis(u, v, nders=2)
        P = self.control_points.reshape(-1, 3)[ctrl]
        x = np.einsum("na,nak->nk", R, P)
        d = np.einsum("nac,nak->cnk", dR, P)
        dd = np.einsum("nac,nak->cnk", ddR, P)
        return x, d[0], d[1], dd[0], dd[1], dd[2]


def points_and_normals(surface, u, v):
    """Surface points (n, 3) and outward unit normals (n, 3) at parameters u, v; at the collapsed pole, which has
    no normal of its own (x_v = 0), the +x axis, the surface normal there."""
    x, xu, xv = surface.derivatives(u, v)[:3]
    normal = np.cross(xu, xv)
    norm = np.linalg.norm(normal, axis=1)
    return x, np.where(norm[:, None] > 1e-12, normal / np.maximum(norm, 1e-300)[:, None], [1.0, 0.0, 0.0])


def closest_parameters(surface, points, n_seed=101, steps=30, tolerance=1e-12):
    """(u, v) in [0, 1]^2 of the surface point nearest to each of points (n, 3): shape (n, 2).

    Seeded by the nearest point of an n_seed x n_seed parameter grid, then Gauss-Newton on |x(u, v) - point|^2,
    clipped to the patch. A small Levenberg term keeps the step defined at a collapsed pole, where x_v = 0 and any v
    is the answer.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    t = np.linspace(0.0, 1.0, n_seed)
    seeds = np.stack([g.ravel() for g in np.meshgrid(t, t, indexing="ij")], axis=1)
    _, nearest = cKDTree(surface.evaluate(seeds[:, 0], seeds[:, 1])).query(points)
    uv = seeds[nearest]
    active = np.arange(len(points))
    scale = np.ptp(surface.control_points.reshape(-1, 3), axis=0).max()
    for _ in range(steps):
        ctrl, R, dR, _ = surface.basis(uv[active, 0], uv[active, 1], nders=1)
        P = surface.control_points.reshape(-1, 3)[ctrl]
        x = np.einsum("na,nak->nk", R, P)
        J = np.einsum("nac,nak->nkc", dR, P)  # (n, 3, 2): x_u, x_v
        JtJ = np.einsum("nkc,nkd->ncd", J, J)
        JtJ += (1e-12 * scale ** 2 + 1e-9 * np.trace(JtJ, axis1=1, axis2=2))[:, None, None] * np.eye(2)
        step = np.linalg.solve(JtJ, np.einsum("nkc,nk->nc", J, points[active] - x)[..., None])[..., 0]
        new = np.clip(uv[active] + step, 0.0, 1.0)
        moved = np.abs(new - uv[active]).max(axis=1)
        uv[active] = new
        active = active[moved > tolerance]
        if len(active) == 0:
            break
    return uv


def _basis_at_unique(knots, degree, x, nders):
    """bspline_basis evaluated once per distinct x: tensor-product quadrature repeats each coordinate many times."""
    unique, inverse = np.unique(x, return_inverse=True)
    span, ders = bspline_basis(knots, degree, unique, nders)
    return span[inverse], ders[inverse]


def _readonly(array):
    array = np.array(array)
    array.flags.writeable = False
    return array


def _homogeneous(surface, direction):
    """Weighted control points (w P, w) with the refined direction first: shape (n_dir, n_other, 4)."""
    Pw = np.concatenate([surface.control_points * surface.weights[..., None], surface.weights[..., None]], axis=2)
    return np.moveaxis(Pw, direction, 0)


def _from_homogeneous(surface, direction, Pw, knots, degree):
    Pw = np.moveaxis(Pw, 0, direction)
    degrees = list(surface.degree)
    degrees[direction] = degree
    all_knots = list(surface.knots)
    all_knots[direction] = knots
    weights = Pw[..., 3]
    return NurbsSurface(tuple(degrees), tuple(all_knots), Pw[..., :3] / weights[..., None], weights)


def _check_direction(direction):
    if direction not in (0, 1):
        raise ValueError(f"direction must be 0 (u) or 1 (v), got {direction}")


def insert_knots(surface, direction, new_knots):
    """Boehm knot insertion (A5.1), one knot at a time, in homogeneous coordinates: the surface is unchanged."""
    _check_direction(direction)
    p = surface.degree[direction]
    knots = np.array(surface.knots[direction])
    Pw = _homogeneous(surface, direction)
    for x in np.sort(np.atleast_1d(np.asarray(new_knots, dtype=float))):
        if not knots[0] < x < knots[-1]:
            raise ValueError(f"new_knots must lie strictly inside ({knots[0]}, {knots[-1]}), got {x}")
        k = int(find_span(knots, p, x)[0])
        s = int(np.sum(knots == x))
        if s >= p:
            raise ValueError(f"new_knots: knot {x} would exceed multiplicity {p}")
        Q = np.empty((Pw.shape[0] + 1,) + Pw.shape[1:])
        Q[:k - p + 1] = Pw[:k - p + 1]
        Q[k - s + 1:] = Pw[k - s:]
        i = np.arange(k - p + 1, k - s + 1)
        alpha = ((x - knots[i]) / (knots[i + p] - knots[i]))[:, None, None]
        Q[i] = alpha * Pw[i] + (1.0 - alpha) * Pw[i - 1]
        knots = np.insert(knots, k + 1, x)
        Pw = Q
    return _from_homogeneous(surface, direction, Pw, knots, p)


def elevate_degree(surface, direction, times):
    """Exact degree elevation by `times` in one direction.

    The elevated space (degree p + t, every interior knot's multiplicity raised by t) contains the homogeneous
    surface, so interpolating it at the Greville abscissae of that space reproduces it exactly.
    """
    _check_direction(direction)
    if int(times) != times or times < 0:
        raise ValueError(f"times must be a non-negative integer, got {times}")
    if times == 0:
        return surface
    p = surface.degree[direction]
    knots = np.asarray(surface.knots[direction])
    q = p + int(times)
    breaks, mult = np.unique(knots, return_counts=True)
    new_knots = np.repeat(breaks, mult + int(times))
    n_new = len(new_knots) - q - 1
    greville = np.array([new_knots[i + 1:i + q + 1].mean() for i in range(n_new)])
    Pw = _homogeneous(surface, direction)
    span_old, N_old = bspline_basis(knots, p, greville, 0)
    values = np.einsum("na,nab->nb", N_old[:, 0], Pw[span_old[:, None] - p + np.arange(p + 1)]
                       .reshape(n_new, p + 1, -1))
    span_new, N_new = bspline_basis(new_knots, q, greville, 0)
    collocation = np.zeros((n_new, n_new))
    np.put_along_axis(collocation, span_new[:, None] - q + np.arange(q + 1), N_new[:, 0], axis=1)
    Qw = np.linalg.solve(collocation, values).reshape((n_new,) + Pw.shape[1:])
    return _from_homogeneous(surface, direction, Qw, new_knots, q)


def graded_breaks(n_spans, ratio=1.0, toward=1):
    """Break points 0 = t_0 < ... < t_m = 1 of m = n_spans knot spans whose lengths form a geometric sequence, the
    span at the end `toward` (0 or 1) `ratio` times shorter than the span at the other end (ratio 1: uniform).

    A boundary layer of width delta needs spans of about delta/p there and nothing finer elsewhere: a geometric
    sequence puts a fixed fraction of the spans in each decade of distance from that end.
    """
    if int(n_spans) != n_spans or n_spans < 1:
        raise ValueError(f"n_spans must be an integer >= 1, got {n_spans}")
    if not ratio >= 1.0:
        raise ValueError(f"ratio must be >= 1, got {ratio}")
    if toward not in (0, 1):
        raise ValueError(f"toward must be 0 or 1, got {toward}")
    lengths = float(ratio) ** (-np.arange(n_spans) / max(n_spans - 1, 1))  # shortest at t = 1
    lengths = lengths if toward == 1 else lengths[::-1]
    breaks = np.concatenate([[0.0], np.cumsum(lengths)]) / lengths.sum()
    breaks[-1] = 1.0
    return breaks


def held_ratio(n_spans, n_spans0, ratio0):
    """The ratio of graded_breaks(n_spans, ratio) whose shortest span equals that of graded_breaks(n_spans0,
    ratio0), for n_spans >= n_spans0 (so ratio <= ratio0); 1 (uniform) where uniform spans are already that short."""
    if n_spans < n_spans0:
        raise ValueError(f"n_spans must be >= n_spans0 = {n_spans0}, got {n_spans}")
    target = np.diff(graded_breaks(n_spans0, ratio0))[-1]
    if 1.0 / n_spans <= target:
        return 1.0
    low, high = 1.0, float(ratio0)  # the shortest span falls monotonically with the ratio
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if np.diff(graded_breaks(n_spans, mid))[-1] > target else (low, mid)
    return 0.5 * (low + high)


@dataclass(frozen=True)
class EdgeGrading:
    """Knot spans equal on the zone [t_c, 1], t_c = edge - margin (1 - edge), and growing in geometric progression
    from t_c toward t = 0, where the span is `ratio` times the zone's (the glued bead: its contact edge at `edge`).

    The breaks are phi(i / m) of one C1 map phi for every number of spans m, so the spline spaces of m and 2m spans
    are nested and h = 1 / m is the refinement parameter of a Richardson sequence: exponential on [0, s_c],
    phi = t_c (1 - (e^(beta (1 - s / s_c)) - 1) / (e^beta - 1)) with beta = ln(ratio), linear on [s_c, 1], s_c from
    phi' being continuous at s_c. A glued contact's edge is a curve across the tensor-product net that no knot line
    follows; the zone holds the whole edge and the band where its strain jump decays.
    """

    edge: float
    ratio: float = 1.0
    margin: float = 1.0

    def __post_init__(self):
        if not 0.0 < self.edge < 1.0:
            raise ValueError(f"edge must lie in (0, 1), got {self.edge}")
        if not self.ratio >= 1.0:
            raise ValueError(f"ratio must be >= 1, got {self.ratio}")
        if not 0.0 <= self.margin < self.edge / (1.0 - self.edge):
            raise ValueError(f"margin must lie in [0, edge / (1 - edge)), got {self.margin}")

    def breaks(self, n_spans):
        if int(n_spans) != n_spans or n_spans < 1:
            raise ValueError(f"n_spans must be an integer >= 1, got {n_spans}")
        t_c = self.edge - self.margin * (1.0 - self.edge)
        beta = np.log(self.ratio)
        slope = t_c * beta / np.expm1(beta) if beta > 0 else t_c  # s_c phi'(s_c) of the exponential part
        s_c = slope / (slope + 1.0 - t_c)
        s = np.linspace(0.0, 1.0, int(n_spans) + 1)
        outer = t_c * (1.0 - np.expm1(beta * (1.0 - s / s_c)) / np.expm1(beta) if beta > 0 else s / s_c)
        breaks = np.where(s <= s_c, outer, t_c + (1.0 - t_c) * (s - s_c) / (1.0 - s_c))
        breaks[0], breaks[-1] = 0.0, 1.0
        return breaks


def knot_breaks(n_spans, grading):
    """Breaks of n_spans knot spans: grading an EdgeGrading, or (ratio, toward) of graded_breaks."""
    return grading.breaks(n_spans) if isinstance(grading, EdgeGrading) else graded_breaks(n_spans, *grading)


def k_refine(surface, degree, ctrl_per_dir, grading=((1.0, 1), (1.0, 1))):
    """k-refinement: elevate each direction to `degree`, then insert single knots until each direction has exactly
    `ctrl_per_dir` control points (int or per-direction pair for both arguments).

    The inserted knots are the interior breaks of graded_breaks(n_new + 1, ratio, toward), one (ratio, toward) pair
    (or an EdgeGrading) per direction in `grading` (ratio 1: uniformly spaced). On a patch that is one Bezier span
    in a direction they become its knot vector there; knot insertion keeps the surface, so grading never changes
    the geometry.
    """
    degrees = np.broadcast_to(np.asarray(degree, dtype=int), (2,))
    targets = np.broadcast_to(np.asarray(ctrl_per_dir, dtype=int), (2,))
    for d in range(2):
        if degrees[d] < surface.degree[d]:
            raise ValueError(f"degree must be >= the surface degree {surface.degree}, got {degree}")
        if targets[d] < degrees[d] + 1:
            raise ValueError(f"ctrl_per_dir must be >= degree + 1 = {degrees[d] + 1}, got {ctrl_per_dir}")
        surface = elevate_degree(surface, d, degrees[d] - surface.degree[d])
        n_new = targets[d] - surface.shape[d]
        if n_new < 0:
            raise ValueError(f"ctrl_per_dir {ctrl_per_dir} is below the {surface.shape[d]} control points "
                             f"already present in direction {d}")
        if n_new > 0:
            surface = insert_knots(surface, d, knot_breaks(n_new + 1, grading[d])[1:-1])
    return surface
