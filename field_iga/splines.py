"""Univariate B-spline spaces on [0, 1] (open knot vectors, chosen C0 lines) and their graded breakpoints."""
from dataclasses import dataclass

import numpy as np

from shell_iga import nurbs
from shell_iga.nurbs import bspline_basis


@dataclass(frozen=True)
class SplineSpace:
    """Degree p on an open knot vector: interior knots simple (C^{p-1}) except the C0 lines, of multiplicity p."""

    degree: int
    knots: np.ndarray

    @property
    def n(self) -> int:
        return len(self.knots) - self.degree - 1

    @property
    def breaks(self) -> np.ndarray:
        return np.unique(self.knots)

    def basis(self, x, nders=1):
        """span (n,) and ders (n, nders + 1, p + 1) at the points x (shell_iga.nurbs.bspline_basis)."""
        return bspline_basis(self.knots, self.degree, x, nders)


def spline_space(degree: int, breaks, c0=()) -> SplineSpace:
    """The space of degree p on the sorted breakpoints (0 and 1 included), C0 across the breakpoints in c0."""
    if int(degree) != degree or degree < 1:
        raise ValueError(f"degree must be an integer >= 1, got {degree}")
    breaks = np.unique(np.concatenate([np.asarray(breaks, float), np.asarray(c0, float)]))
    if breaks[0] != 0.0 or breaks[-1] != 1.0:
        raise ValueError(f"breakpoints must run from 0 to 1, got {breaks[0]} .. {breaks[-1]}")
    interior = breaks[1:-1]
    multiplicity = np.where(np.isin(interior, np.asarray(c0, float)), degree, 1)
    knots = np.concatenate([np.zeros(degree + 1), np.repeat(interior, multiplicity), np.ones(degree + 1)])
    return SplineSpace(int(degree), knots)


def graded_breaks(segments) -> np.ndarray:
    """Breakpoints of consecutive segments (start, end, n_elements, ratio): the element lengths of one segment form
    a geometric series whose last element is `ratio` times its first (ratio 1: uniform)."""
    out = [np.array([segments[0][0]], float)]
    for start, end, n, ratio in segments:
        if int(n) != n or n < 1:
            raise ValueError(f"elements per segment must be an integer >= 1, got {n}")
        # shell_iga's geometric spans on [0, 1], shortest at the end `toward`: the first for ratio >= 1
        unit = nurbs.graded_breaks(int(n), max(ratio, 1.0 / ratio), 0 if ratio >= 1 else 1)
        segment = start + (end - start) * unit[1:]
        segment[-1] = end  # exactly: the segment ends are C0 lines of the map
        out.append(segment)
    breaks = np.concatenate(out)
    breaks[-1] = segments[-1][1]
    return breaks
