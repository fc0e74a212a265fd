"""Accelerations of the staggered fixed point x = G(x) of Algorithm 1 (x: the reduced control-net displacement,
G: field on x, then the shell equilibrium under its loads). Each is one small object, as in preCICE: `next(x, g)`
takes the iterate and its image and returns the next iterate; `new_step()` starts an attempt at a voltage step,
`step_converged()` says that the attempt converged (only then may its secants serve later steps); `map_changed()`
says that G has jumped (a new field mesh), so no difference may be taken across that iteration.

- `Plain`: x_{j+1} = G(x_j), the printed Algorithm 1.
- `Aitken`: x_{j+1} = x_j + omega_j r_j with Aitken's dynamic omega (Irons and Tuck 1969; Kuttler and Wall 2008).
- `IQNILS`: interface quasi-Newton with an inverse Jacobian from least squares (Degroote, Bruggeman, Haelterman
  and Vierendeels 2009), secant columns of the last `reuse` converged voltage steps kept, nearly dependent columns
  dropped by a QR filter (Haelterman et al. 2016).
"""
from __future__ import annotations

from collections import deque

import numpy as np

ACCELERATIONS = ("iqn-ils", "aitken", "none")


class Plain:
    def new_step(self):
        pass

    def step_converged(self):
        pass

    def saved(self) -> dict:
        """What a resumed run needs to continue as this one would (arrays for state.npz): nothing here."""
        return {}

    def restore(self, saved: dict):
        pass

    def map_changed(self):
        pass

    def next(self, x, g):
        return g


class Aitken(Plain):
    """omega_1 = 1 (so a step that converges in two iterations is plain Algorithm 1), then Aitken's update
    omega_j = -omega_{j-1} r_{j-1} . (r_j - r_{j-1}) / |r_j - r_{j-1}|^2, clipped to [0.05, 1]."""

    def __init__(self):
        self.new_step()

    def new_step(self):
        self.omega, self.r_prev = 1.0, None

    def map_changed(self):
        self.r_prev = None

    def next(self, x, g):
        r = g - x
        if self.r_prev is not None:
            dr = r - self.r_prev
            self.omega = float(np.clip(-self.omega * (self.r_prev @ dr) / max(dr @ dr, 1e-300), 0.05, 1.0))
        self.r_prev = r
        return x + self.omega * r


class IQNILS(Plain):
    """x_{j+1} = g_j + W alpha, alpha = argmin |V alpha + r_j|: V holds differences of the residuals r = g - x,
    W the matching differences of g. Without a column yet, x_{j+1} = x_j + omega_0 r_j.

    The quasi-Newton model captures the few modes that the plain iteration over-amplifies (at the dimples'
    eversion, the fixed-point map's Jacobian has eigenvalues well below -1 there: Aitken's single omega cannot
    damp them and leave the rest undamped), while the rest of the update is G's own.
    """

    def __init__(self, reuse=2, omega0=0.5, filter_eps=1e-3, max_columns=30):
        self.reuse, self.omega0, self.filter_eps, self.max_columns = reuse, omega0, filter_eps, max_columns
        self.old = deque(maxlen=reuse) if reuse > 0 else None
        self.V, self.W = [], []
        self.last = None  # (r, g) of the previous iteration of this step

    def new_step(self):
        """An attempt starts with no secants of its own: those of an attempt that failed (and was cut) are dropped,
        they are differences of another voltage's map."""
        self.V, self.W, self.last = [], [], None

    def step_converged(self):
        if self.old is not None and self.V:
            self.old.appendleft((self.V, self.W))
        self.V, self.W, self.last = [], [], None

    def map_changed(self):
        self.last = None

    def saved(self) -> dict:
        """The secants later steps will reuse (those of the last `reuse` converged steps)."""
        steps = list(self.old or ())
        if not steps:
            return {}
        return {"iqn_counts": np.array([len(V) for V, _ in steps]),
                "iqn_V": np.array([v for V, _ in steps for v in V]), "iqn_W": np.array([w for _, W in steps for w in W])}

    def restore(self, saved: dict):
        if not saved or self.old is None:
            return
        ends = np.cumsum(saved["iqn_counts"])
        # fresh arrays, not rows of the saved matrix: a dot product's rounding can depend on its operands'
        # alignment, and a resumed run must repeat the uninterrupted one bit for bit
        self.old.extend(([np.array(v) for v in saved["iqn_V"][end - n:end]],
                         [np.array(w) for w in saved["iqn_W"][end - n:end]])
                        for n, end in zip(saved["iqn_counts"], ends))
        self.V, self.W, self.last = [], [], None

    def next(self, x, g):
        r = g - x
        if self.last is not None:
            self.V.insert(0, r - self.last[0])
            self.W.insert(0, g - self.last[1])
        self.last = (r, g)
        V, W = self._columns()
        if not V:
            return x + self.omega0 * r
        Q, R, keep = qr_filtered(np.column_stack(V), self.filter_eps)
        if not keep:
            return x + self.omega0 * r
        alpha = np.linalg.solve(R, -(Q.T @ r))
        return g + np.column_stack([W[k] for k in keep]) @ alpha

    def _columns(self):
        V, W = list(self.V), list(self.W)
        for old_V, old_W in (self.old or ()):
            V += old_V
            W += old_W
        return V[:self.max_columns], W[:self.max_columns]


def qr_filtered(V, eps):
    """Economy QR of the columns of V (newest first), dropping each column whose part orthogonal to those kept
    before it is below eps times its norm (the QR1 filter): a nearly dependent secant pair would make the least
    squares problem ill-posed. Returns Q (m, k), R (k, k) upper triangular and the kept column indices."""
    keep, Q, R_cols = [], [], []
    for k in range(V.shape[1]):
        v = V[:, k]
        norm = np.linalg.norm(v)
        if norm == 0.0:
            continue
        coefficients = np.array([q @ v for q in Q])
        w = v - (np.column_stack(Q) @ coefficients if Q else 0.0)
        w_norm = np.linalg.norm(w)
        if w_norm < eps * norm:
            continue
        Q.append(w / w_norm)
        R_cols.append(np.concatenate([coefficients, [w_norm]]))
        keep.append(k)
    if not keep:
        return None, None, []
    R = np.zeros((len(keep), len(keep)))
    for j, col in enumerate(R_cols):
        R[:len(col), j] = col
    return np.column_stack(Q), R, keep


def make_acceleration(name: str, reuse: int = 2):
    if name == "iqn-ils":
        return IQNILS(reuse=reuse)
    if name == "aitken":
        return Aitken()
    if name == "none":
        return Plain()
    raise ValueError(f"acceleration must be one of {', '.join(ACCELERATIONS)}, got {name!r}")
