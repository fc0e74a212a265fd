"""The symmetry-reduced octant shell model: total energy (eq. 26) W_int(X + T a) - load q_ext . T a, its residual
(eq. 33) and consistent tangent (Appendix A) in the reduced dofs a, and the cell diameters of Section 5.1."""
import copy
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from shell_iga.assembly import TERMS, ShellEnergy, Tangent
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.loads import tweezers_loads
from shell_iga.newton import BandOrdering
from shell_iga.quadrature import gauss_quadrature
from shell_iga.symmetry import symmetry_reduction


@dataclass(frozen=True)
class Diameters:
    """Whole-cell diameters [um] (Figure 3a): axial along z (tweezers, field), transverse along y, polar along x."""

    axial: float
    transverse: float
    polar: float


class ShellModel:
    """One octant of the cell, u = T a (symmetry planes x, y, z = 0), under the dead load q_ext = load * load_pattern.

    load_pattern: full-dof control forces (3 n_ctrl,) per unit load, zero by default. Implements the problem
    interface of shell_iga.newton: energy, residual, tangent and feasible at reduced dofs a.
    """

    def __init__(self, surface, params, terms=TERMS, load_pattern=None, n_gauss=None, symmetry=symmetry_reduction):
        self.surface = surface
        self.quad = gauss_quadrature(surface, n_gauss)
        self.X = surface.control_points.reshape(-1)
        self.shell = ShellEnergy(self.quad, self.X, params, terms, copies=8)
        self.T = symmetry(*surface.shape, surface.control_points).tocsr()  # the patch's own (bead_patch: pole on z)
        self.T_t = self.T.T.tocsr()
        self.n_dof = self.T.shape[1]
        self._cache = (None, None)
        self._samples = _DiameterSampler(surface)
        self.load_pattern = None
        self.reduced_load = None
        self._set_load_pattern(load_pattern)

    def _set_load_pattern(self, load_pattern):
        q = np.zeros(3 * self.surface.n_ctrl) if load_pattern is None else np.asarray(load_pattern, dtype=float)
        if q.shape != (3 * self.surface.n_ctrl,):
            raise ValueError(f"load_pattern must have shape ({3 * self.surface.n_ctrl},), got {q.shape}")
        self.load_pattern = q
        self.reduced_load = self.T_t @ q

    def with_load_pattern(self, load_pattern):
        """The same model (sharing quadrature, energy and symmetry data) under another load pattern."""
        other = copy.copy(self)
        other._cache = (None, None)
        other._set_load_pattern(load_pattern)
        return other

    def _check(self, a):
        a = np.asarray(a, dtype=float)
        if a.shape != (self.n_dof,):
            raise ValueError(f"a must have shape ({self.n_dof},), got {a.shape}")
        return a

    def displacement(self, a):
        """Full control-point displacements u = T a, shape (3 n_ctrl,)."""
        return self.T @ self._check(a)

    def current_control_points(self, a):
        """x = X + T a (eq. 30), shape (n_ctrl, 3)."""
        return (self.X + self.displacement(a)).reshape(-1, 3)

    def current_surface(self, a):
        return self.surface.with_control_points(self.current_control_points(a))

    def _internal(self, a, with_tangent):
        """(q_int, the Tangent of T^T K_int T or None) at a, cached: Newton asks for the tangent at the point whose
        residual the line search just accepted (it asks for residuals only, a tenth of the cost), and the tangent
        then reuses that residual (4 ms of a 40 x 40 iteration)."""
        key = self._check(a).tobytes()
        cached = self._cache[1] if self._cache[0] == key else None
        if cached is None or (with_tangent and cached[1] is None):
            q_int, K = self.shell.residual_and_tangent(self.X + self.T @ a, with_tangent, cached is None,
                                                       self._reduction() if with_tangent else None)
            self._cache = (key, (q_int if cached is None else cached[0], K))
        return self._cache[1]

    def _reduction(self):
        """The energy's Reduction for T, kept while T is (RigidBeadModel replaces T after this constructor)."""
        if getattr(self, "_reduced", (None,))[0] is not self.T:
            self._reduced = (self.T, self.shell.reduction(self.T))
        return self._reduced[1]

    def energy(self, a, load):
        """W = W_int(X + T a) - load q_ext . T a (eq. 26) [pN um] of the octant."""
        return self.shell.energy(self.X + self.displacement(a)) - load * (self.reduced_load @ a)

    def residual(self, a, load):
        """r = T^T (load q_ext - q_int) (eq. 33)."""
        return load * self.reduced_load - self.T_t @ self._internal(a, False)[0]

    def tangent(self, a, load):
        """T^T K_int T (A.1) with the volume term's rank-one parts reduced to T^T g."""
        K = self._internal(a, True)[1]
        return Tangent(K.sparse, K.rank_one, self._band_order())

    def _band_order(self):
        """The reduced dofs in the order of the first control point each moves (the net row by row, u major): the
        p + 1 rows an element couples make the tangent banded, 3 (p + 1) n_v wide (newton.TangentSolver)."""
        if getattr(self, "_order", (None,))[0] is not self.T:  # RigidBeadModel replaces T after this constructor
            T = self.T.tocsc()
            T.sort_indices()
            first = T.indices[T.indptr[:-1]]  # every reduced dof moves some control point
            self._order = (self.T, BandOrdering(np.argsort(first, kind="stable")))
        return self._order[1]

    def lumped_area(self):
        """m_I = int R_I dA over the reference surface, per control point (n_ctrl,); partition of unity makes
        sum m_I the octant's area."""
        _, area = normal_and_area(current_state(self.quad, self.X.reshape(-1, 3)))
        return np.bincount(self.quad.ctrl.ravel(), weights=(self.quad.R * (area * self.quad.weight)[:, None]).ravel(),
                           minlength=self.surface.n_ctrl)

    def drag_matrix(self):
        """Reduced diagonal D = T^T diag(m_I, m_I, m_I) T: the drag of a fluid on the membrane per unit velocity and
        viscous coefficient, lumped to the control points (for pseudo-transient continuation)."""
        return sp.diags(self.T_t.multiply(self.T_t) @ np.repeat(self.lumped_area(), 3)).tocsr()

    def feasible(self, a):
        """Every spectrin link below L_max (eq. 16_2) at every quadrature point."""
        ratio = self.shell.max_stretch_ratio(self.X + self.displacement(a))
        return bool(np.isfinite(ratio) and ratio < 1.0)

    def diameters(self, a):
        """Whole-cell diameters from the deformed octant: 2 max z, 2 max y, 2 max x over the surface."""
        extent = self._samples.max_coordinates(self.current_surface(a))
        return Diameters(axial=2 * extent[2], transverse=2 * extent[1], polar=2 * extent[0])


class _DiameterSampler:
    """max over the surface of each coordinate: a tabulated grid, then zooms onto the best sample."""

    def __init__(self, surface, n_grid=65, n_zoom=9, zooms=6):
        t = np.linspace(0.0, 1.0, n_grid)
        self.u, self.v = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
        self.ctrl, self.R = surface.basis(self.u, self.v, nders=0)[:2]
        self.h = 1.0 / (n_grid - 1)
        self.n_zoom, self.zooms = n_zoom, zooms

    def max_coordinates(self, surface):
        X = np.einsum("na,nak->nk", self.R, surface.control_points.reshape(-1, 3)[self.ctrl])
        k = np.arange(3)
        best = np.argmax(X, axis=0)
        u0, v0, value, h = self.u[best], self.v[best], X[best, k], self.h
        # the three coordinates' zoom grids in one evaluation: 11 ms a call at p = 3, 10 x 10 against 20 ms with one
        # evaluation per coordinate (the cost is per call, not per point); the same samples, the same maxima
        for _ in range(self.zooms):
            t = np.linspace(-h, h, self.n_zoom)
            du, dv = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
            u, v = np.clip(u0[:, None] + du, 0, 1), np.clip(v0[:, None] + dv, 0, 1)
            x = surface.evaluate(u.ravel(), v.ravel()).reshape(3, -1, 3)[k, :, k]  # coordinate k on grid k
            j = np.argmax(x, axis=1)
            better = x[k, j] > value
            u0, v0, value = (np.where(better, a, b) for a, b in ((u[k, j], u0), (v[k, j], v0), (x[k, j], value)))
            h *= 2.0 / (self.n_zoom - 1)
        return value


def tweezers_model(surface, params, terms=TERMS, contact_diameter_um=1.1, n_gauss=None):
    """ShellModel whose load is the bead force F [pN] of Section 5.1 (the octant carries F / 4)."""
    return ShellModel(surface, params, terms, tweezers_loads(surface, 1.0, contact_diameter_um), n_gauss)
