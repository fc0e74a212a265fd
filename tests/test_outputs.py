"""The run outputs' own writers: the VTU surface is meshio's file, and the plot drawn by the child process is the
one drawn in-process."""
import numpy as np
import pytest

from coupling.outputs import DiametersPlotter, plot_diameters, write_surface_vtu
from coupling.writer import VTK_TETRA, write_vtu


def test_surface_vtu_is_the_file_meshio_writes(tmp_path):
    meshio = pytest.importorskip("meshio")
    rng = np.random.default_rng(3)
    points, triangles = rng.random((40, 3)), rng.integers(0, 40, (60, 3))
    data = {"displacement_um": rng.random((40, 3)), "stretch_1": rng.random((40, 1)), "tension": rng.random(40)}
    write_surface_vtu(tmp_path / "own.vtu", points, triangles, data)
    meshio.write(str(tmp_path / "meshio.vtu"), meshio.Mesh(points, [("triangle", triangles)], point_data=data),
                 file_format="vtu", binary=True, compression=None)
    theirs = [line for line in (tmp_path / "meshio.vtu").read_bytes().splitlines() if not line.startswith(b"<!--")]
    assert (tmp_path / "own.vtu").read_bytes().splitlines() == theirs
    back = meshio.read(tmp_path / "own.vtu")
    assert np.array_equal(back.points, points) and np.array_equal(back.cells[0].data, triangles)
    assert all(np.array_equal(back.point_data[k].reshape(v.shape), v) for k, v in data.items())


def test_tetrahedra_vtu_with_cell_data_is_the_file_meshio_writes(tmp_path):
    # the coupled run's potential_<step>.vtu (coupling.fields.fem.FieldSolver.write_potential): the arrays of
    # field_fem.output.potential_cells, the file meshio writes, without importing it
    meshio = pytest.importorskip("meshio")
    rng = np.random.default_rng(4)
    points, tetrahedra = rng.random((48, 3)), np.arange(48).reshape(-1, 4)
    data = {"phi_in_re_V": rng.random(48), "phi_abs_V": rng.random(48)}
    tags = rng.integers(1, 3, 12).astype(np.int32)
    write_vtu(tmp_path / "own.vtu", points, tetrahedra, VTK_TETRA, data, {"region": tags})
    meshio.write(str(tmp_path / "meshio.vtu"), meshio.Mesh(points, [("tetra", tetrahedra)], point_data=data,
                                                           cell_data={"region": [tags]}),
                 file_format="vtu", binary=True, compression=None)
    theirs = [line for line in (tmp_path / "meshio.vtu").read_bytes().splitlines() if not line.startswith(b"<!--")]
    assert (tmp_path / "own.vtu").read_bytes().splitlines() == theirs
    back = meshio.read(tmp_path / "own.vtu")
    assert np.array_equal(back.cells[0].data, tetrahedra) and np.array_equal(back.cell_data["region"][0], tags)


def test_plot_from_the_child_process_is_the_in_process_plot(tmp_path):
    steps = [{"load": f, "axial_um": 8 + 0.04 * f, "transverse_um": 8 - 0.01 * f, "polar_um": 2.5} for f in (0, 50, 100)]
    options = {"reference": {"paper": ([100.0], [11.0])},
               "measured": {"load": np.array([50.0]), "axial_um": np.array([10.1]), "axial_sd_um": np.array([0.2])}}
    DiametersPlotter().plot(tmp_path / "child.png", steps, "F [pN]", **options)
    plot_diameters(tmp_path / "here.png", steps, "F [pN]", **options)
    assert (tmp_path / "child.png").read_bytes() == (tmp_path / "here.png").read_bytes()
    with pytest.raises(RuntimeError, match="the plotting process failed"):
        DiametersPlotter().plot(tmp_path / "missing" / "x.png", steps, "F [pN]")


def test_the_coupled_plot_marks_the_papers_force_on_the_force_axis(tmp_path, monkeypatch):
    """Issue 22, item 17: the paper's 140.8 pN is a marker on the force's own axis, and the diameters' stars stay
    on the diameters' axis."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from coupling.outputs import plot_diameters

    figures = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: figures.append(self))
    steps = [{"load": v, "axial_um": 8 + v, "transverse_um": 7.6 - v / 4, "polar_um": 2.5 - v / 4,
              "force_z_half_pN": 35 * v ** 2} for v in (0.0, 1.0, 2.0)]
    plot_diameters(tmp_path / "d.png", steps, "V", extra=("force_z_half_pN", "F"),
                   reference={"paper, 2 V": ([2.0] * 3, [12.05, 5.56, 1.90])},
                   extra_reference={"paper, 2 V: 140.8 pN": ([2.0], [140.8])})
    diameters, force = figures[0].axes
    marks = {line.get_label(): line.get_xydata().tolist() for line in force.lines}
    assert marks["paper, 2 V: 140.8 pN"] == [[2.0, 140.8]]
    stars = [line for line in diameters.lines if line.get_label() == "paper, 2 V"]
    assert len(stars) == 1 and stars[0].get_xydata().tolist() == [[2.0, 12.05], [2.0, 5.56], [2.0, 1.9]]
    assert "paper, 2 V: 140.8 pN" in [t.get_text() for t in diameters.get_legend().get_texts()]
    assert force.get_ylim() == (0.0, pytest.approx(1.6 * 140.8))  # the force's end well below the axial star
