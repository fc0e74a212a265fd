"""Maxwell-stress traction on the membrane (eqs. 45-51) at given points of the exact surface: the shell's load."""
import numpy as np

from field_fem import _dolfinx, maxwell
from field_fem.potential import TAGS
from field_fem.side_evaluation import AnchoredSide, side_values

SIDES = (("in", "cell"), ("out", "fluid"))


class Anchors:
    """Rank 0's anchors (per side (cell, fluid) a pair (corners (n, 4), barycentric (n, 4)), `meshes.anchors`) found
    in a field mesh's cells once, for the samples of every solution on it and on its moves (a collective call)."""

    def __init__(self, field_mesh, anchors):
        comm = field_mesh.mesh.comm
        anchors = comm.bcast(anchors if comm.rank == 0 else None)
        self.field_mesh = field_mesh
        self.sides = [AnchoredSide(field_mesh.mesh, _side_cells(field_mesh, region), *anchors[k], comm)
                      for k, (_, region) in enumerate(SIDES)]


def _side_cells(field_mesh, region):
    return _dolfinx.owned_cells_near(field_mesh.cell_tags, field_mesh.facet_tags, TAGS[region], TAGS["membrane"])


def membrane_traction(solution, points, normals, anchors=None):
    """Jump, both sides' fields and f_gamma at points (n, 3) um with outward unit normals (n, 3).

    anchors: None to find each side's cell by searching near each point; per side (cell, fluid) a pair
    (corners (n, 4), barycentric (n, 4)) that fixes the cell and the reference point (`meshes.anchors`), the points
    then only where the caller says they are; or those made into Anchors on the solution's field mesh, for solve
    after solve (made on every rank). Rank 0's points, normals and anchors are used (broadcast), and every rank
    returns the same dict of plain arrays:
    jump = Phi_out - Phi_in (n,) complex V; phi_in, phi_out (n,) V; e_in, e_out (n, 3) complex V/um;
    traction f_gamma (n, 3) Pa.
    """
    field_mesh = solution.placed()
    comm = field_mesh.mesh.comm
    points, normals, anchored = comm.bcast((np.asarray(points, float), np.asarray(normals, float), anchors is not None)
                                           if comm.rank == 0 else None)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"points and normals must both be (n, 3), got {points.shape} and {normals.shape}")
    normals = normals / np.linalg.norm(normals, axis=1)[:, None]
    if anchored and not isinstance(anchors, Anchors):
        anchors = Anchors(field_mesh, anchors)  # rank 0's, broadcast
    if anchors is not None and anchors.field_mesh is not field_mesh:
        raise ValueError("anchors: made on another field mesh than the solution's")
    sides = {}
    for k, ((side, region), u) in enumerate(zip(SIDES, (solution.phi_in, solution.phi_out))):
        sides[side] = (side_values(u, _side_cells(field_mesh, region), points, comm) if not anchored
                       else anchors.sides[k].values(u))
    return maxwell.interface_samples(sides, normals, solution.membrane_admittance, solution.sigma_in,
                                     solution.sigma_out, solution.eps_in, solution.eps_out)
