"""Volumetric NURBS patches of the octant box [0, Lx] x [0, Ly] x [0, Lz] that conform to the membrane patch.

Both patches keep the membrane's (u, v): u the meridian from the collapsed pole on +x, v the azimuth from the plane
z = 0 to the plane y = 0 (docs/architecture.md), and add w, so that the membrane is a patch face (not a fit):
- interior Omega_1, X = w S(u, v): the scaled-boundary map toward the cell centre. w = 0 is the centre (one point),
  u = 0 the segment of the x axis from the centre to the pole, v = 0 on z = 0, v = 1 on y = 0, u = 1 on x = 0;
- fluid Omega_2, linear in w through four layers: the membrane (w = 0), its offset O by delta along the normal
  (w = 1/4), an intermediate surface M (w = 1/2, O projected radially onto the sphere of radius R_mid)
  and the box (w = 1); O and M are least-squares fits in the membrane's own space. The offset layer makes the
  fluid's first cells leave the membrane along its normal: a radial loft is nearly tangent to the RBC's dimple
  flank (cos(x, n) = 0.06 at rest), and there it gave 6 % traction differences against FEM.
  The three outer faces x = Lx, y = Ly, z = Lz are the image of w = 1 with kinks on the C0 knot lines u = u1 and
  v = v1: x = Lx for u < u1, y = Ly for u > u1, v < v1, z = Lz for u > u1, v > v1, so the box corner is (u1, v1).
  u = 0 is the x axis from the pole to (Lx, 0, 0).
The layers share the rational (u, v) basis of the membrane (its weights), so each patch is a trivariate NURBS with
w-degree 1: X(u, v, w) = sum_k L_k(w) sum_ij R_ij(u, v) P_ijk, L_k the hat functions of the layers.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from shell_iga.nurbs import NurbsSurface, bspline_basis, insert_knots


class DegenerateParametrisation(ValueError):
    """A patch map with det J <= 0 somewhere: the mesher's refusal of a degenerate mesh, for splines."""


@dataclass(frozen=True)
class VolumePatch:
    """Layers of control nets over one (u, v) NURBS space (knots, weights of `surface`), linear in w between them."""

    name: str
    surface: NurbsSurface  # its knots and weights define the (u, v) basis; its control points are layers[0]
    layers: np.ndarray  # (n_layers, n_u, n_v, 3)
    w_layers: np.ndarray  # (n_layers,) from 0 to 1

    def hats(self, w):
        """L_k(w) and dL_k/dw (n_layers, n): piecewise linear; the derivative is one-sided at the layers."""
        w = np.atleast_1d(np.asarray(w, float))
        k = np.clip(np.searchsorted(self.w_layers, w, side="right") - 1, 0, len(self.w_layers) - 2)
        h = self.w_layers[k + 1] - self.w_layers[k]
        t = (w - self.w_layers[k]) / h
        L = np.zeros((len(self.w_layers), w.size))
        dL = np.zeros_like(L)
        cols = np.arange(w.size)
        L[k, cols], L[k + 1, cols] = 1.0 - t, t
        dL[k, cols], dL[k + 1, cols] = -1.0 / h, 1.0 / h
        return L, dL

    def map(self, u, v, w):
        """X (n, 3) and J (n, 3, 3) with columns dX/du, dX/dv, dX/dw at the points (u, v, w)."""
        ctrl, R, dR, _ = self.surface.basis(u, v, nders=1)
        P = self.layers.reshape(len(self.layers), -1, 3)[:, ctrl]  # (k, n, a, 3)
        S = np.einsum("na,knai->kni", R, P)
        dS = np.einsum("nac,knai->ckni", dR, P)
        L, dL = self.hats(w)
        X = np.einsum("kn,kni->ni", L, S)
        J = np.stack([np.einsum("kn,kni->ni", L, dS[0]), np.einsum("kn,kni->ni", L, dS[1]),
                      np.einsum("kn,kni->ni", dL, S)], axis=2)
        return X, J

    def breaks(self):
        """Where the map is only C^k: the (u, v) knots and the layers (quadrature must not straddle them)."""
        return np.unique(self.surface.knots[0]), np.unique(self.surface.knots[1]), np.asarray(self.w_layers)


@dataclass(frozen=True)
class FluidFrame:
    """What the fluid patch keeps from the reference membrane: the kink lines, the refined (u, v) space and B."""

    box: tuple
    corner_uv: tuple  # (u1, v1)
    intermediate_radius: float
    insert: tuple  # knots inserted into the membrane, per direction, to make u1, v1 C0 lines
    B: np.ndarray  # (n_u, n_v, 3)
    offset: float  # delta, um
    samples: tuple  # (u, v) of the least-squares fits, strictly inside the patch (normals defined)
    # the refined space's basis at the samples, sparse, A and its derivatives A_u, A_v, and the factorised A^T A:
    # (A, lu, A_u, A_v), kept for every membrane of the run (its knots and weights are the reference's, `space`)
    fit: object
    gap: float  # R_mid - (reference extent + delta): the reference offset's least distance to the sphere, um
    space: NurbsSurface  # the refined reference membrane, whose knots and weights the fit's basis is of


@dataclass(frozen=True)
class OctantPatches:
    membrane: NurbsSurface
    interior: VolumePatch
    fluid: VolumePatch
    frame: FluidFrame


def _snap_symmetry(net, pole):
    """Control rows on the symmetry planes exactly there: v = 0 on z = 0, v = 1 on y = 0, u = 1 on x = 0, and the
    collapsed u = 0 row at the pole, so patch faces lie on the planes bit for bit."""
    net = np.array(net)
    net[:, 0, 2] = 0.0
    net[:, -1, 1] = 0.0
    net[-1, :, 0] = 0.0
    net[0, :, :] = pole
    return net


def _c0_insertions(surface, direction, at):
    """Knots to insert so that `at` has multiplicity p in that direction (a C0 line of the refined surface)."""
    p = surface.degree[direction]
    present = int(np.sum(np.isclose(surface.knots[direction], at, rtol=0, atol=1e-14)))
    return (float(at),) * max(p - present, 0)


def _refined(membrane, insert):
    s = membrane
    for d in range(2):
        if insert[d]:
            s = insert_knots(s, d, np.array(insert[d]))
    return s


def _greville(knots, p):
    knots = np.asarray(knots)
    n = len(knots) - p - 1
    return np.array([knots[i + 1:i + p + 1].mean() for i in range(n)])


def box_face_map(u, v, box, corner_uv):
    """The piecewise bilinear map of the unit square onto the outer faces x = Lx, y = Ly, z = Lz (see module doc)."""
    Lx, Ly, Lz = box
    u1, v1 = corner_uv
    u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
    # the L-shaped path (y, z)(v) along the far edges of the plane x = const
    y = np.where(v <= v1, Ly, Ly * (1.0 - v) / (1.0 - v1))
    z = np.where(v <= v1, Lz * v / v1, Lz)
    s = np.clip(u / u1, 0.0, 1.0)
    x = np.where(u <= u1, Lx, Lx * (1.0 - (u - u1) / (1.0 - u1)))
    return np.stack([x, np.where(u <= u1, s * y, y), np.where(u <= u1, s * z, z)], axis=-1)


def _on_grid(surface, t):
    """Surface points (n, n, 3) on the tensor grid t x t, from the univariate bases as dense tables: a few products
    of (n, n_u) and (n, n_v) matrices where evaluate() forms the rational basis at n^2 points (0.033 s at n = 201)."""
    tables = []
    for d in range(2):
        p = surface.degree[d]
        span, ders = bspline_basis(surface.knots[d], p, t, 0)
        N = np.zeros((len(t), surface.shape[d]))
        N[np.arange(len(t))[:, None], span[:, None] - p + np.arange(p + 1)] = ders[:, 0]
        tables.append(N)
    w = surface.weights
    Pw = np.concatenate([surface.control_points * w[..., None], w[..., None]], axis=-1)  # homogeneous (w P, w)
    H = np.einsum("ua,abk,vb->uvk", tables[0], Pw, tables[1], optimize=True)
    return H[..., :3] / H[..., 3:]


def fluid_frame(reference, box, intermediate_radius=None, offset=None, n_grid=201):
    """Kink lines, box layer and the least-squares fit from the reference membrane (kept through deformation)."""
    box = tuple(float(L) for L in box)
    t = np.linspace(0.0, 1.0, n_grid)
    X = _on_grid(reference, t)
    extent = float(np.linalg.norm(X, axis=-1).max())
    R_mid = float(intermediate_radius or 0.5 * (extent + min(box)))
    if not extent < R_mid < min(box):
        raise DegenerateParametrisation(f"intermediate radius {R_mid:g} um must lie between the membrane "
                                        f"(out to {extent:.4g} um) and the nearest box face ({min(box):g} um)")
    # (u1, v1): the membrane point seen from the centre in the direction of the box corner
    uu, vv = (g.ravel() for g in np.meshgrid(t[1:-1], t[1:-1], indexing="ij"))
    X = X[1:-1, 1:-1].reshape(-1, 3)  # the grid's interior points
    best = np.argmax(X @ (np.array(box) / np.linalg.norm(box)) / np.linalg.norm(X, axis=1))
    corner = (float(uu[best]), float(vv[best]))
    insert = (_c0_insertions(reference, 0, corner[0]), _c0_insertions(reference, 1, corner[1]))
    space = _refined(reference, insert)
    # M: least squares in the refined space of R_mid S / |S|, sampled 4 times per control point and direction
    pu, pv = space.degree
    n_s = 4 * max(space.shape)
    s = (np.arange(n_s) + 0.5) / n_s
    su, sv = (g.ravel() for g in np.meshgrid(s, s, indexing="ij"))
    ctrl, R, dR, _ = space.basis(su, sv, nders=1)
    rows = np.arange(0, ctrl.size + 1, ctrl.shape[1])  # CSR written directly: one row per sample, in order
    A, A_u, A_v = (sp.csr_matrix((T.ravel(), ctrl.ravel(), rows), shape=(su.size, space.n_ctrl))
                   for T in (R, dR[:, :, 0], dR[:, :, 1]))
    fit = (A, splu((A.T @ A).tocsc()), A_u, A_v)  # normal equations, factorised once for every membrane of the run
    gu, gv = _greville(space.knots[0], pu), _greville(space.knots[1], pv)
    B = box_face_map(gu[:, None], gv[None, :], box, corner)
    B = _snap_symmetry(B, [box[0], 0.0, 0.0])
    delta = float(offset if offset is not None else 0.15 * (R_mid - extent))
    return FluidFrame(box, corner, R_mid, insert, B, delta, (su, sv), fit, R_mid - extent - delta, space)


def _least_squares(fit, target, shape):
    A, lu = fit[:2]
    return lu.solve(np.asarray(A.T @ target)).reshape(shape + (3,))


def intermediate_radius(frame: FluidFrame, O):
    """Radius of the intermediate surface M on the rays through the offset points O (n, 3): R_mid, except where
    the offset comes within half the reference's gap of it; there M keeps half that gap beyond the offset (and
    at most halfway to the box), so that a stretched tip pushes M outward instead of crossing it. The two are
    joined by a C1 quadratic over +-gap / 4, so that every membrane whose offset keeps the reference's distance
    to the sphere within a quarter gap has M the sphere exactly (the resting cell's M is unchanged)."""
    r = np.linalg.norm(O, axis=1)
    d = O / r[:, None]
    with np.errstate(divide="ignore"):
        to_box = np.min(np.where(d > 1e-12, np.array(frame.box) / np.maximum(d, 1e-12), np.inf), axis=1)
    follow = r + np.minimum(0.5 * frame.gap, 0.5 * (to_box - r))
    R, k = frame.intermediate_radius, 0.25 * frame.gap
    blend = R + (follow - R + k) ** 2 / (4.0 * k)
    return np.where(follow <= R - k, R, np.where(follow >= R + k, follow, blend))


def offset_layers(frame: FluidFrame, space: NurbsSurface):
    """Control nets of the membrane offset O = S + delta n and of M = R O / |O|, its radial projection onto the
    sphere R = R_mid (beyond a stretched tip: intermediate_radius), both fitted in the refined space. Projecting O
    rather than S keeps the cells between them unfolded: (M - O) . n_O = (R / |O| - 1) O . n_O with
    O . n_O ~ S . n + delta > 0, where S . n alone is only 0.06 |S| on the RBC's dimple flank."""
    if not (all(np.array_equal(a, b) for a, b in zip(space.knots, frame.space.knots))
            and np.array_equal(space.weights, frame.space.weights)):
        raise ValueError("offset_layers: the membrane's knots or weights are not the frame's reference membrane's")
    A, _, A_u, A_v = frame.fit
    P = space.control_points.reshape(-1, 3)
    x, xu, xv = A @ P, A_u @ P, A_v @ P  # the membrane and its tangents at the samples
    n = np.cross(xu, xv)
    n /= np.linalg.norm(n, axis=1)[:, None]
    # the pole's normal is the x axis (the patch is symmetric about it)
    O = _snap_symmetry(_least_squares(frame.fit, x + frame.offset * n, space.shape),
                       space.control_points[0, 0] + [frame.offset, 0.0, 0.0])
    on_O = frame.fit[0] @ O.reshape(-1, 3)
    radius = intermediate_radius(frame, on_O)
    M = _least_squares(frame.fit, radius[:, None] * on_O / np.linalg.norm(on_O, axis=1)[:, None], space.shape)
    return O, _snap_symmetry(M, [float(intermediate_radius(frame, O[0, :1])[0]), 0.0, 0.0])


def octant_patches(membrane, frame: FluidFrame) -> OctantPatches:
    """Interior and fluid patches on this membrane (the reference or a deformed one with the same knots)."""
    P = membrane.control_points
    interior = VolumePatch("interior", membrane, np.stack([np.zeros_like(P), P]), np.array([0.0, 1.0]))
    space = _refined(membrane, frame.insert)
    O, M = offset_layers(frame, space)
    fluid = VolumePatch("fluid", space, np.stack([space.control_points, O, M, frame.B]), np.array([0.0, 0.25, 0.5, 1.0]))
    return OctantPatches(membrane, interior, fluid, frame)
