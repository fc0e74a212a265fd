"""The membrane's traces on the symmetry planes must be simple curves: gmsh 4.8 aborts the whole process (an
uncatchable C++ throw) when it meshes a plane bounded by a self-intersecting curve, so they are checked first.
"""

import gmsh
import numpy as np

from meshes.quality import MeshQualityError


def polyline_self_intersects(points):
    """True if two non-adjacent segments of the planar polyline points (n, 2) cross (touching is not seen)."""
    a, b = points[:-1], points[1:]
    n = len(a)
    pairs = np.triu(np.ones((n, n), dtype=bool), 2)
    if n > 1 and np.linalg.norm(points[0] - points[-1]) == 0.0:
        pairs[0, n - 1] = False  # first and last segments of a closed loop share a point

    def side(r):
        """sign((b_i - a_i) x (r_j - a_i)) for every segment i (rows) and point r_j (columns): the pairs' own
        products and differences as broadcast tables (indexing 180k pairs out of (n, 2) arrays took 0.7 s for one
        600-point trace)."""
        return np.sign((b[:, :1] - a[:, :1]) * (r[None, :, 1] - a[:, 1:])
                       - (b[:, 1:] - a[:, 1:]) * (r[None, :, 0] - a[:, :1]))

    start, end = side(a), side(b)  # where segment j's ends lie against segment i's line; transposed: i's against j
    return bool(np.any(pairs & (start * end < 0) & (start.T * end.T < 0)))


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
