"""Converged values from refinement sequences (Richardson extrapolation) and the cheapest run per accuracy level."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq

RATE_BOUNDS = (0.05, 30.0)  # a fitted rate outside this is not asymptotic convergence


@dataclass(frozen=True)
class Extrapolation:
    """u(n) = value + b n^-rate fitted through the finest points; `error` estimates |value - u_exact|."""

    value: float
    error: float
    rate: float | None
    method: str
    n_used: tuple[float, ...]


def _ratio_gap(r: float, h: np.ndarray, ratio: float) -> float:
    return (h[0] ** r - h[1] ** r) / (h[1] ** r - h[2] ** r) - ratio


def extrapolate(n, values) -> Extrapolation:
    """Richardson extrapolation on the finest three of a sequence at resolutions n (h = 1/n, e.g. n control points
    per direction).

    Three points of u = a + b h^r fix a, b and r: (u1 - u2)/(u2 - u3) = (h1^r - h2^r)/(h2^r - h3^r) has one root
    r > 0 when the differences share a sign (monotone convergence); the estimated error is the correction
    |a - u3|. A sequence that oscillates or has fewer than three points gives its finest value, with the last
    change |u3 - u2| as the error estimate.
    """
    n, u = np.asarray(n, dtype=float), np.asarray(values, dtype=float)
    keep = np.isfinite(u)
    n, u = n[keep], u[keep]
    if n.size == 0:
        raise ValueError("values: no finite value to extrapolate")
    order = np.argsort(n)
    n, u = n[order], u[order]
    if len(np.unique(n)) != n.size:
        raise ValueError(f"n = {n.tolist()}: refinement levels must be distinct")
    if n.size == 1:
        return Extrapolation(float(u[0]), float("nan"), None, "single run", (float(n[0]),))
    tail = tuple(float(k) for k in n[-3:])
    last_change = abs(float(u[-1] - u[-2]))
    finest = Extrapolation(float(u[-1]), last_change, None, "finest run", tail[-2:])
    if n.size < 3:
        return finest
    h, (u1, u2, u3) = 1.0 / n[-3:], u[-3:]
    if u1 == u2 or u2 == u3 or np.sign(u1 - u2) != np.sign(u2 - u3):
        return replace(finest, method="finest run (not monotone)")
    ratio = (u1 - u2) / (u2 - u3)
    lo, hi = RATE_BOUNDS
    if _ratio_gap(lo, h, ratio) * _ratio_gap(hi, h, ratio) > 0:
        return replace(finest, method="finest run (rate out of range)")
    r = brentq(_ratio_gap, lo, hi, args=(h, ratio), xtol=1e-12)
    b = (u2 - u3) / (h[1] ** r - h[2] ** r)
    a = u3 - b * h[2] ** r
    return Extrapolation(float(a), abs(float(a - u3)), float(r), "Richardson (finest three)", tail)


def best_extrapolation(groups: dict) -> tuple[object, Extrapolation] | None:
    """Among per-degree extrapolations {key: Extrapolation}, the one with the smallest finite error estimate."""
    finite = {k: e for k, e in groups.items() if np.isfinite(e.error)}
    if not finite:
        return None
    key = min(finite, key=lambda k: finite[k].error)
    return key, finite[key]


def relative_error(value: float, reference: float) -> float:
    return abs(value - reference) / abs(reference)


def cheapest(rows: list[dict], reference: float, level: float, quantity: str = "axial_um",
             cost: str = "wall_s") -> dict | None:
    """The successful row of least `cost` whose `quantity` is within relative `level` of the reference."""
    good = [r for r in rows if r["status"] == "ok" and np.isfinite(r[quantity])
            and relative_error(r[quantity], reference) <= level]
    return min(good, key=lambda r: r[cost]) if good else None
