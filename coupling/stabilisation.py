"""A spring along the shell's softest mode that makes the partitioned scheme's shell solve well posed at the
dimples' eversion, without changing the coupled solution.

Measured on the default scene (docs/instability.md): from about 1.69 V the shell alone, under the frozen loads of
the last field, has a pair of folds (the central dimple snaps between two shapes, pole at x ~ 1.0 and 1.1 um), so
the map G of Algorithm 1 is steep and multi-valued there and the shell's Newton solve picks a branch. The field's
load change along that mode, l = phi . dq/da phi, is negative: it resists the inflation, and the coupled problem,
of stiffness mu_1 - l along phi, is stable. The shell solve of iteration j therefore carries the field's restoring
stiffness c = -l as a spring anchored at the iterate x_j along the unit softest mode phi:

    W_c(a) = W(a) + c / 2 (phi . (a - x_j))^2.

A fixed point x = G_c(x) leaves the spring unloaded, so it is a fixed point of G: the coupled equilibrium is
unchanged. Along phi, G' = l / mu_1 (about -1.3 at 1.69 V: the plain iteration flips) becomes
G_c' = (l + c) / (mu_1 + c), zero for the exact c. phi is the lowest eigenvector of the shell tangent at the step's
start (one shift-invert Lanczos), l a finite difference of the loads along it (one more field solve a step).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, eigsh

from shell_iga.newton import TangentSolver

PROBE_BELOW = 20.0
"""With coupling.probe_below = PROBE_BELOW, a step measures its stiffness (a probe) only where |mu_1| < PROBE_BELOW |l_pred|, l_pred the last measured
field stiffness l scaled by (V / V_measured)^2 (the loads go with V^2). Elsewhere the spring changes the
contraction along phi, G_c' = (l + c) / (mu_1 + c), by about c / mu_1 < 1 / PROBE_BELOW, so the predicted c,
however far off, is good enough. Measured on the default scene (docs/field_reuse.md): l / V^2 changes by up to
4x over the steps where this skips the probe."""


class SpringProblem:
    """The shell problem plus the spring c / 2 (phi . (a - anchor))^2 (energy, residual, tangent, feasible)."""

    def __init__(self, problem, anchor, mode, stiffness):
        self.problem, self.anchor, self.mode, self.c = problem, np.asarray(anchor, float), mode, float(stiffness)

    def energy(self, a, load):
        return self.problem.energy(a, load) + 0.5 * self.c * (self.mode @ (a - self.anchor)) ** 2

    def residual(self, a, load):
        return self.problem.residual(a, load) - self.c * (self.mode @ (a - self.anchor)) * self.mode

    def tangent(self, a, load):
        tangent = self.problem.tangent(a, load)
        return replace(tangent, rank_one=tuple(tangent.rank_one) + ((self.c, self.mode),))

    def feasible(self, a):
        return self.problem.feasible(a)


def softest_mode(tangent):
    """The lowest eigenpair (mu, unit phi) of a symmetric Tangent (sparse + rank-one terms), by Lanczos on
    (K - sigma)^-1 with sigma just below zero (the fold makes mu ~ 0, possibly negative)."""
    n = tangent.sparse.shape[0]
    sigma = -1e-3 * float(np.median(np.abs(tangent.sparse.diagonal())))
    shifted = TangentSolver(replace(tangent, sparse=(tangent.sparse - sigma * sp.identity(n, format="csr"))))
    K = LinearOperator((n, n), matvec=tangent.matvec, dtype=float)
    inverse = LinearOperator((n, n), matvec=shifted.solve, dtype=float)
    v0 = np.ones(n) / np.sqrt(n)  # a fixed start: the same mode, to round-off, in every run
    mu, phi = eigsh(K, k=1, sigma=sigma, OPinv=inverse, v0=v0, which="LM", tol=1e-8)
    phi = phi[:, 0]
    return float(mu[0]), phi * np.sign(phi[np.argmax(np.abs(phi))])


class SoftModeSpring:
    """The spring of one voltage step: its mode, the lowest eigenvector of the shell tangent at the step's first
    iterate x_1, and its stiffness c = -phi . (q(x_1 + eps phi) - q(x_1)) / eps, a finite difference of the reduced
    loads along the mode (one field solve on the same, moved mesh; the map is smooth there: meshes.anchors), kept
    for the whole step so the fixed point iterates on one map. A load change that helps the mode (l > 0) gets no
    spring: a negative one would make the shell solve softer still."""

    def __init__(self, step_um=1e-3, probe_below=0.0):
        self.step_um, self.probe_below = step_um, probe_below
        self.mode, self.mu, self.stiffness = None, None, 0.0
        self.load, self.measured = None, None  # the step's load; (load, l) of the last probe

    def new_step(self, model, x, load=None):
        self.mu, self.mode = softest_mode(model.tangent(x, 0.0))
        self.load, self.stiffness = load, 0.0

    def wants_probe(self) -> bool:
        """Whether this step should measure its stiffness; if not, the stiffness is the predicted one."""
        if self.measured is None or self.load is None or self.probe_below <= 0:
            return True
        v, l = self.measured
        l_pred = l * (self.load / v) ** 2
        self.stiffness = max(-l_pred, 0.0)  # also the stiffness where a probe's mesh broke
        return abs(self.mu) < self.probe_below * abs(l_pred)

    def saved(self) -> dict:
        """What a resumed run needs to decide its probes as this one would (arrays for state.npz)."""
        return {} if self.measured is None else {"spring_measured": np.array(self.measured, dtype=float)}

    def restore(self, saved: dict):
        if "spring_measured" in saved:
            self.measured = tuple(float(v) for v in saved["spring_measured"])

    def probe(self, model):
        """The perturbation eps phi of the reduced dofs (control points move by at most step_um)."""
        return self.step_um / np.abs(model.displacement(self.mode)).max() * self.mode

    def measure(self, probe, q, q_probed) -> float:
        """Set c from the loads at x_1 and at x_1 + probe; returns c."""
        eps = float(probe @ self.mode)
        l = float(self.mode @ (q_probed - q)) / eps
        if self.load is not None:
            self.measured = (float(self.load), l)
        self.stiffness = max(-l, 0.0)
        return self.stiffness

    def problem(self, problem, x):
        if self.mode is None or self.stiffness == 0.0:
            return problem
        return SpringProblem(problem, x, self.mode, self.stiffness)

    def describe(self):
        return "" if self.mode is None else f"  mu_1 {self.mu:.3g}  spring {self.stiffness:.3g}"


class NoSpring:
    """coupling.stabilisation = false: the shell solve of Algorithm 1 exactly as printed."""

    mode = None

    def new_step(self, model, x, load=None):
        pass

    def saved(self) -> dict:
        return {}

    def restore(self, saved: dict):
        pass

    def problem(self, problem, x):
        return problem

    def describe(self):
        return ""
