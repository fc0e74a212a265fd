"""ParaView output of the phasor potential: the arrays of a VTU file, gathered on rank 0 from the solution.

The parallel XDMF/HDF5 writer of dolfinx 0.5.2 deadlocked here between two ranks in the middle of a coupled run
(one rank closing the file while the other still wrote a function), so the potential is gathered and written by
rank 0 alone: linear tetrahedra per cell (vertex values), Phi_in and Phi_out in real and imaginary parts, and the
region tag (1 cell interior, 2 fluid) as cell data. The file is written by coupling.writer.write_vtu
(coupling.fields.fem.FieldSolver.write_potential), meshio's file without importing meshio, which was most of the
run's potential output (0.36 s at load 5).
"""
import numpy as np

from field_fem import _dolfinx


def potential_cells(solution):
    """(points (4 n, 3), cells (n, 4), point data {name: (4 n,)}, region tags (n,)) of the potential on rank 0, None
    elsewhere: each cell's own four vertices, so that each field stays sharp at the membrane. Call on every rank."""
    gathered = _dolfinx.cell_vertex_values([solution.phi_in, solution.phi_out], solution.placed().cell_tags)
    if gathered is None:
        return None
    points, (phi_in, phi_out), tags = gathered
    data = {"phi_in_re_V": phi_in.real, "phi_in_im_V": phi_in.imag,
            "phi_out_re_V": phi_out.real, "phi_out_im_V": phi_out.imag,
            "phi_abs_V": np.abs(np.where(np.repeat(tags, 4) == 1, phi_in, phi_out))}
    return points, np.arange(len(points)).reshape(-1, 4), data, tags

