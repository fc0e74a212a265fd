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

    def __init__(self, step_um=1e-3):
        self.step_um = step_um
        self.mode, self.mu, self.stiffness = None, None, 0.0

    def new_step(self, model, x):
        self.mu, self.mode = softest_mode(model.tangent(x, 0.0))
        self.stiffness = 0.0

    def probe(self, model):
        """The perturbation eps phi of the reduced dofs (control points move by at most step_um)."""
        return self.step_um / np.abs(model.displacement(self.mode)).max() * self.mode

    def measure(self, probe, q, q_probed) -> float:
        """Set c from the loads at x_1 and at x_1 + probe; returns c."""
        eps = float(probe @ self.mode)
        self.stiffness = max(-float(self.mode @ (q_probed - q)) / eps, 0.0)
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

    def new_step(self, model, x):
        pass

    def problem(self, problem, x):
        return problem

    def describe(self):
        return ""
