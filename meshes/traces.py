"""The membrane's traces on the symmetry planes must be simple curves: gmsh 4.8 aborts the whole process (an
uncatchable C++ throw) when it meshes a plane bounded by a self-intersecting curve, so they are checked first.
"""

import gmsh
import numpy as np

from meshes.quality import MeshQualityError


def polyline_self_intersects(points):
    """True if two non-adjacent segments of the planar polyline points (n, 2) cross (touching is not seen)."""
    a, b = points[:-1], points[1:]
    i, j = np.triu_indices(len(a), 2)
    closed = np.linalg.norm(points[0] - points[-1]) == 0.0
    keep = ~(closed & (i == 0) & (j == len(a) - 1))  # first and last segments of a closed loop share a point
    i, j = i[keep], j[keep]

    def orientation(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    d1, d2 = orientation(a[i], b[i], a[j]), orientation(a[i], b[i], b[j])
    d3, d4 = orientation(a[j], b[j], a[i]), orientation(a[j], b[j], b[i])
    return bool(np.any((d1 * d2 < 0) & (d3 * d4 < 0)))


def check_traces(surface, n_samples=600):
    """Raise MeshQualityError if a boundary curve of the OCC surface, in the plane it lies on, crosses itself."""
    for _, curve in gmsh.model.getBoundary([(2, surface)], oriented=False):
        low, high = gmsh.model.getParametrizationBounds(1, curve)
        t = np.linspace(low[0], high[0], n_samples)
        x = np.reshape(gmsh.model.getValue(1, curve, t), (-1, 3))
        span = np.ptp(x, axis=0)
        if span.max() == 0.0:
            continue  # the collapsed pole
        in_plane = np.delete(x, np.argmin(span), axis=1)
        if polyline_self_intersects(in_plane):
            raise MeshQualityError(f"patch: its trace on the plane {'xyz'[np.argmin(span)]} = "
                             f"{x[0, np.argmin(span)]:.3g} crosses itself (a self-intersecting membrane)")
