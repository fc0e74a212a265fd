"""ParaView output of the IGA potential: each patch sampled on a parameter grid, written as hexahedra (meshio VTU),
with the FEM writer's fields (Phi_in, Phi_out in real and imaginary parts, |Phi|, the region tag as cell data)."""
from pathlib import Path

import numpy as np


def _grid(ps, per_element):
    """Parameter grid: every solution breakpoint, each interval cut into per_element pieces."""
    out = []
    for space in ps.spaces:
        b = space.breaks
        t = np.linspace(0.0, 1.0, per_element + 1)[:-1]
        out.append(np.append((b[:-1, None] + np.diff(b)[:, None] * t).ravel(), 1.0))
    return out


def _hexahedra(shape):
    """VTK hexahedra of a structured (n_u, n_v, n_w) point grid numbered (i * n_v + j) * n_w + k."""
    nu, nv, nw = shape
    i, j, k = (a.ravel() for a in np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), np.arange(nw - 1),
                                              indexing="ij"))
    idx = lambda a, b, c: (a * nv + b) * nw + c  # noqa: E731
    return np.stack([idx(i, j, k), idx(i + 1, j, k), idx(i + 1, j + 1, k), idx(i, j + 1, k),
                     idx(i, j, k + 1), idx(i + 1, j, k + 1), idx(i + 1, j + 1, k + 1), idx(i, j + 1, k + 1)], axis=1)


def write_potential(solution, path, per_element=2):
    """Write the potential of both patches to a .vtu file (call on the rank that holds the solution)."""
    import meshio  # pure-Python writer; imports neither gmsh nor dolfinx

    path = Path(path)
    if path.suffix != ".vtu":
        raise ValueError(f"path must end in .vtu, got {path}")
    points, cells, tags, phi_in, phi_out = [], [], [], [], []
    offset = 0
    for tag, side in ((1, "in"), (2, "out")):
        ps = solution.discretisation.sides[side]
        gu, gv, gw = _grid(ps, per_element)
        u, v, w = (a.ravel() for a in np.meshgrid(gu, gv, gw, indexing="ij"))
        X, _ = ps.patch.map(u, v, w)
        phi = solution.values(side, u, v, w)
        hexes = _hexahedra((len(gu), len(gv), len(gw)))
        points.append(X)
        cells.append(hexes + offset)
        tags.append(np.full(len(hexes), tag, dtype=np.int32))
        zero = np.zeros_like(phi)
        phi_in.append(phi if side == "in" else zero)
        phi_out.append(phi if side == "out" else zero)
        offset += len(X)
    phi_in, phi_out = np.concatenate(phi_in), np.concatenate(phi_out)
    data = {"phi_in_re_V": phi_in.real, "phi_in_im_V": phi_in.imag, "phi_out_re_V": phi_out.real,
            "phi_out_im_V": phi_out.imag, "phi_abs_V": np.abs(phi_in + phi_out)}
    meshio.write(str(path), meshio.Mesh(np.concatenate(points), [("hexahedron", np.concatenate(cells))],
                                        point_data=data, cell_data={"region": [np.concatenate(tags)]}),
                 file_format="vtu", binary=True, compression=None)
    return path
