"""ParaView output of the phasor potential: one XDMF file written collectively from the distributed solution."""
from pathlib import Path

from field_fem import _dolfinx


def write_potential(solution, path):
    """Write Phi_in (zero outside Omega_1) and Phi_out (zero outside Omega_2) to an XDMF file (+ .h5).

    Complex values are stored as real and imaginary parts. Must be called on every rank.
    """
    path = Path(path)
    if path.suffix != ".xdmf":
        raise ValueError(f"path must end in .xdmf, got {path}")
    functions = [_dolfinx.geometry_space_copy(u) for u in (solution.phi_in, solution.phi_out)]
    _dolfinx.write_xdmf(path, solution.field_mesh.mesh, functions, ["phi_in", "phi_out"])
    return path
