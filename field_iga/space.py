"""The discrete potential space: a tensor-product B-spline space on each patch (degree p, its own knots), glued into
one numbering where the patch map collapses: coincident control values tied to one unknown (Takacs and Juettler
2011), so Phi is single-valued on the pole axis (u = 0) and at the cell centre (interior w = 0).

The two patches are not glued to each other: each side of the membrane has its own unknowns there, and only the
membrane term of eq. (39) couples them.
"""
from dataclasses import dataclass

import numpy as np

from field_iga.patches import OctantPatches, VolumePatch
from field_iga.splines import SplineSpace, graded_breaks, spline_space


@dataclass(frozen=True)
class Resolution:
    """Degree and elements per direction of each patch family (scene section [field_iga])."""

    degree: int = 3
    elements_uv: int = 8  # u and v, both patches
    elements_interior: int = 4  # w, centre -> membrane
    elements_near: int = 4  # w, offset surface -> intermediate surface
    elements_far: int = 3  # w, intermediate surface -> box
    far_ratio: float = 3.0  # last / first element length from the intermediate surface to the box
    near_ratio: float = 1.0  # last / first element length from the offset to the intermediate surface
    elements_offset: int = 2  # w, membrane -> offset surface

    def __post_init__(self):
        if int(self.degree) != self.degree or self.degree < 1:
            raise ValueError(f"degree must be an integer >= 1, got {self.degree}")
        for name in ("elements_uv", "elements_interior", "elements_near", "elements_far", "elements_offset"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)}")
        if not (self.far_ratio > 0 and self.near_ratio > 0):
            raise ValueError(f"far_ratio and near_ratio must be > 0, got {self.far_ratio}, {self.near_ratio}")

    def scaled(self, factor: int) -> "Resolution":
        """Every element count times factor (h-refinement by 1 / factor)."""
        return Resolution(self.degree, self.elements_uv * factor, self.elements_interior * factor,
                          self.elements_near * factor, self.elements_far * factor, self.far_ratio, self.near_ratio,
                          self.elements_offset * factor)


@dataclass(frozen=True)
class PatchSpace:
    patch: VolumePatch
    spaces: tuple  # SplineSpace per direction u, v, w
    dofs: np.ndarray  # (n_a, n_b, n_c) global unknown of each tensor-product basis function
    quadrature_breaks: tuple  # per direction: solution and map breakpoints together

    @property
    def degree(self):
        return tuple(s.degree for s in self.spaces)


@dataclass(frozen=True)
class Discretisation:
    patches: OctantPatches
    interior: PatchSpace
    fluid: PatchSpace
    n_dof: int
    resolution: Resolution

    @property
    def sides(self):
        return {"in": self.interior, "out": self.fluid}


def _uniform_with(n, c0):
    """n uniform elements on [0, 1] with the C0 line c0 added; a uniform breakpoint closer than h/3 to c0 gives way."""
    breaks = np.linspace(0.0, 1.0, n + 1)
    if c0 is None:
        return breaks, ()
    near = np.abs(breaks - c0) < 1.0 / (3 * n)
    near[[0, -1]] = False
    return np.union1d(breaks[~near], [c0]), (c0,)


def _numbering(shape, collapsed, start):
    """Global unknown of each (a, b, c): the rows collapsed into one point share one unknown."""
    ids = np.arange(int(np.prod(shape))).reshape(shape)
    if "u0" in collapsed:  # u = 0 is a segment of the x axis: one value per w
        ids[0, :, :] = ids[0, :1, :]
    if "w0" in collapsed:  # w = 0 is the cell centre: one value
        ids[:, :, 0] = ids[0, 0, 0]
    _, compact = np.unique(ids, return_inverse=True)
    return compact.reshape(shape) + start


def _patch_space(patch, spaces, collapsed, start):
    shape = tuple(s.n for s in spaces)
    dofs = _numbering(shape, collapsed, start)
    breaks = tuple(np.union1d(s.breaks, b) for s, b in zip(spaces, patch.breaks()))
    return PatchSpace(patch, tuple(spaces), dofs, breaks)


def discretise(patches: OctantPatches, resolution: Resolution) -> Discretisation:
    p, r = resolution.degree, resolution
    u1, v1 = patches.frame.corner_uv
    uniform = np.linspace(0.0, 1.0, r.elements_uv + 1)
    interior_spaces = (spline_space(p, uniform), spline_space(p, uniform),
                       spline_space(p, np.linspace(0.0, 1.0, r.elements_interior + 1)))
    bu, cu = _uniform_with(r.elements_uv, u1)
    bv, cv = _uniform_with(r.elements_uv, v1)
    bw = graded_breaks([(0.0, 0.25, r.elements_offset, 1.0), (0.25, 0.5, r.elements_near, r.near_ratio),
                        (0.5, 1.0, r.elements_far, r.far_ratio)])
    fluid_spaces = (spline_space(p, bu, cu), spline_space(p, bv, cv), spline_space(p, bw, (0.25, 0.5)))
    interior = _patch_space(patches.interior, interior_spaces, ("u0", "w0"), 0)
    fluid = _patch_space(patches.fluid, fluid_spaces, ("u0",), int(interior.dofs.max()) + 1)
    return Discretisation(patches, interior, fluid, int(fluid.dofs.max()) + 1, resolution)


def unknowns_bound(resolution: Resolution) -> int:
    """An upper bound of discretise(...).n_dof from the resolution alone, without the patches: the fluid's C0 lines at
    the frame's corner (u1, v1) taken as added breakpoints (one element more in u and in v; `_uniform_with` may
    instead move a breakpoint there). Exact in w and in the interior; a scene's size is known before any geometry."""
    p, r = resolution.degree, resolution
    n_uv, n_c = r.elements_uv + p, r.elements_interior + p
    # the interior: u = 0 ties each (b) row to one unknown per w, w = 0 ties the whole (a, b) plane to one
    interior = n_uv * n_uv * n_c - (n_uv - 1) * n_c - (n_uv - 1) * n_uv
    n_f = r.elements_uv + 1 + p + (p - 1)  # + one element and a p-fold knot at the C0 line
    n_w = r.elements_offset + r.elements_near + r.elements_far + p + 2 * (p - 1)  # C0 at w = 0.25, 0.5
    fluid = n_f * n_f * n_w - (n_f - 1) * n_w
    return int(interior + fluid)


def basis_at(ps: PatchSpace, u, v, w):
    """Unknowns (n, n_loc), values N (n, n_loc) and parametric gradients dN (n, n_loc, 3) of the patch's basis at the
    points (u, v, w): tensor products of the univariate bases, p + 1 per direction."""
    n = np.size(u)
    ders, index = [], []
    for space, x in zip(ps.spaces, (u, v, w)):
        span, d = space.basis(np.broadcast_to(x, (n,)), 1)
        ders.append(d)
        index.append(span[:, None] - space.degree + np.arange(space.degree + 1))
    dofs = ps.dofs[index[0][:, :, None, None], index[1][:, None, :, None], index[2][:, None, None, :]].reshape(n, -1)
    (u0, u1), (v0, v1), (w0, w1) = ((d[:, 0], d[:, 1]) for d in ders)
    product = lambda a, b, c: np.einsum("na,nb,nc->nabc", a, b, c).reshape(n, -1)  # noqa: E731
    N = product(u0, v0, w0)
    dN = np.stack([product(u1, v0, w0), product(u0, v1, w0), product(u0, v0, w1)], axis=2)
    return dofs, N, dN
