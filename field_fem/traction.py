"""Maxwell-stress traction on the membrane (eqs. 45-51) at given points of the exact surface: the shell's load."""
import numpy as np

from field_fem import _dolfinx, maxwell
from field_fem.potential import TAGS
from field_fem.side_evaluation import anchored_side_values, side_values


def membrane_traction(solution, points, normals, anchors=None):
    """Jump, both sides' fields and f_gamma at points (n, 3) um with outward unit normals (n, 3).

    anchors: None to find each side's cell by searching near each point, or per side (cell, fluid) a pair
    (corners (n, 4), barycentric (n, 4)) that fixes the cell and the reference point (`meshes.anchors`); the points
    are then only where the caller says they are. Rank 0's points, normals and anchors are used (broadcast), and
    every rank returns the same dict of plain arrays:
    jump = Phi_out - Phi_in (n,) complex V; phi_in, phi_out (n,) V; e_in, e_out (n, 3) complex V/um;
    traction f_gamma (n, 3) Pa.
    """
    field_mesh = solution.placed()
    comm = field_mesh.mesh.comm
    points, normals, anchors = comm.bcast((np.asarray(points, float), np.asarray(normals, float), anchors)
                                          if comm.rank == 0 else None)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"points and normals must both be (n, 3), got {points.shape} and {normals.shape}")
    normals = normals / np.linalg.norm(normals, axis=1)[:, None]
    sides = {}
    for k, (side, u, region) in enumerate((("in", solution.phi_in, "cell"), ("out", solution.phi_out, "fluid"))):
        cells = _dolfinx.owned_cells_near(field_mesh.cell_tags, field_mesh.facet_tags, TAGS[region],
                                          TAGS["membrane"])
        sides[side] = (side_values(u, cells, points, comm) if anchors is None
                       else anchored_side_values(u, cells, *anchors[k], comm))
    return maxwell.interface_samples(sides, normals, solution.membrane_admittance, solution.sigma_in,
                                     solution.sigma_out, solution.eps_in, solution.eps_out)
