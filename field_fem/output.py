"""ParaView output of the phasor potential: a VTU file written on rank 0 from the gathered solution.

The parallel XDMF/HDF5 writer of dolfinx 0.5.2 deadlocked here between two ranks in the middle of a coupled run
(one rank closing the file while the other still wrote a function), so the potential is gathered and written by
rank 0 alone with meshio: linear tetrahedra per cell (vertex values), Phi_in and Phi_out in real and imaginary
parts, and the region tag (1 cell interior, 2 fluid) as cell data.
"""
from pathlib import Path

import numpy as np

from field_fem import _dolfinx


def write_potential(solution, path):
    """Write Phi_in (zero outside Omega_1) and Phi_out (zero outside Omega_2) to a .vtu file. Call on every rank."""
    path = Path(path)
    if path.suffix != ".vtu":
        raise ValueError(f"path must end in .vtu, got {path}")
    field_mesh = solution.placed()
    gathered = _dolfinx.cell_vertex_values([solution.phi_in, solution.phi_out], field_mesh.cell_tags)
    if gathered is not None:
        import meshio

        points, (phi_in, phi_out), tags = gathered
        cells = np.arange(len(points)).reshape(-1, 4)
        data = {"phi_in_re_V": phi_in.real, "phi_in_im_V": phi_in.imag,
                "phi_out_re_V": phi_out.real, "phi_out_im_V": phi_out.imag,
                "phi_abs_V": np.abs(np.where(np.repeat(tags, 4) == 1, phi_in, phi_out))}
        meshio.write(str(path), meshio.Mesh(points, [("tetra", cells)], point_data=data,
                                            cell_data={"region": [tags]}),
                     file_format="vtu", binary=True, compression=None)
    return path
