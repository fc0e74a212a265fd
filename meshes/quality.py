"""Tetrahedron quality (signed mean ratio of the corners, Jacobian ratio of curved cells) and its acceptance test.

gmsh 4.8 has no getElementQualities, so the measures are computed here from the node arrays.
"""

import numpy as np

from meshes.simplex import jacobians


class MeshQualityError(ValueError):
    """The mesh (or the domain it was built from) is inverted or degenerate."""


def mean_ratio(points, cells):
    """Signed mean ratio 12 (3|V|)^(2/3) / sum l_ij^2 of the corner tetrahedra: 1 regular, 0 flat, < 0 inverted."""
    x = points[cells[:, :4]]
    volume = np.einsum("ci,ci->c", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6.0
    i, j = np.triu_indices(4, 1)
    edge_sq = np.sum((x[:, i] - x[:, j]) ** 2, axis=(1, 2))
    return np.sign(volume) * 12.0 * np.cbrt(3.0 * np.abs(volume)) ** 2 / edge_sq


def _lattice(n):
    """The points a/n of the reference tetrahedron (a_i >= 0, sum a_i <= n): the nodes of the P_n lattice."""
    a = np.array([(i, j, k) for i in range(n + 1) for j in range(n + 1 - i) for k in range(n + 1 - i - j)])
    return a / n


def jacobian_ratio(points, cells, n_samples=3):
    """min det J / max det J over a P_n lattice of each cell: 1 for straight cells, <= 0 for inverted curved ones."""
    if cells.shape[1] == 4:
        return np.sign(mean_ratio(points, cells))
    det = det3(jacobians(points, cells, _lattice(n_samples)))
    return det.min(axis=1) / np.abs(det).max(axis=1)


def det3(J):
    """det of (..., 3, 3) matrices by the triple product: np.linalg.det's LU per matrix took 0.011 of the 0.018 s
    CPU of a moved mesh's quality check (3300 P2 cells x 20 points, 52 moves a default run); equal to round-off."""
    a, b, c = J[..., 0], J[..., 1], J[..., 2]  # columns
    return ((a[..., 0] * (b[..., 1] * c[..., 2] - b[..., 2] * c[..., 1]))
            - (a[..., 1] * (b[..., 0] * c[..., 2] - b[..., 2] * c[..., 0]))
            + (a[..., 2] * (b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0])))


def check_quality(shape, curvature, min_quality):
    """Raise MeshQualityError unless every cell is positively oriented and no flatter than min_quality."""
    if shape.size == 0:
        raise MeshQualityError("mesh has no cells")
    if shape.min() <= 0.0 or curvature.min() <= 0.0:
        n_bad = int(np.count_nonzero((shape <= 0.0) | (curvature <= 0.0)))
        raise MeshQualityError(f"{n_bad} inverted cells (min mean ratio {shape.min():.3g}, "
                               f"min Jacobian ratio {curvature.min():.3g})")
    if shape.min() < min_quality:
        raise MeshQualityError(f"degenerate cells: min mean ratio {shape.min():.3g} < min_quality={min_quality}")
