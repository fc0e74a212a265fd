"""The field's size before it is built (issue 22, item 7): the FEM field's unknowns from the mesh size field's law
against a gmsh mesh it was not fitted to, the IGA field's bound against the discretisation, and a field too big for
the memory refused by its key before any mesh or patch is made."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_input_error, child_env

from coupling.budget import fem_field_cells
from coupling.scene import load_scene
from field_iga.patches import fluid_frame, octant_patches
from field_iga.space import Resolution, discretise, unknowns_bound
from shell_iga.geometry import rbc_octant

ROOT = Path(__file__).resolve().parent.parent


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "coupling.run", *args], capture_output=True, text=True, cwd=ROOT,
                          env=child_env(OPENBLAS_NUM_THREADS="1"), timeout=timeout)


@pytest.mark.parametrize("overrides", [["field_mesh.membrane_size_um=0.5"],  # between the fitted 0.6 and 0.4
                                       ["field_mesh.growth=0.5", "field_mesh.max_size_um=3"]])
def test_the_fem_unknowns_law_predicts_a_gmsh_mesh_it_was_not_fitted_to(overrides):
    from coupling.model import membrane_patch
    from meshes.domain import build_octant_domain

    scene = load_scene(ROOT / "scenes" / "rbc_field.toml", overrides)
    m = scene["field_mesh"]
    mesh = build_octant_domain(membrane_patch(scene)[0], m["box_um"], m["membrane_size_um"], m["growth"],
                               m["max_size_um"], order=2 if m["element"] == "P2" else 1)
    # the law's layers and box (fitted at growth 0.3 and 8 other sizes) against the mesh gmsh makes
    assert abs(fem_field_cells(scene) / len(mesh.cells) - 1) < 0.15


@pytest.mark.parametrize("n", [20, 28, 40])
def test_the_fem_unknowns_law_on_the_triangle_shell_predicts_meshes_it_was_not_fitted_to(n):
    """The triangle shell's finer triangles make the cells next to the membrane (fitted at n = 16, 24, 32 on the
    2 V runs): gmsh's mesh of the rest cell at n = 20, 28, 40 within 10 % (measured -1.4, -0.6, +5.8 %), where the
    IGA shell's law alone is the same at every n (at n = 40 less than half the cells)."""
    from meshes.triangulated import build_triangulated_domain
    from shell_fem.mesh import octant_mesh

    scene = load_scene(ROOT / "scenes" / "electrodeformation_fem_shell.toml",
                       [f"discretization.fem_elements_per_edge={n}"])
    m, octant = scene["field_mesh"], octant_mesh(n)
    mesh = build_triangulated_domain(octant.X, octant.triangles, box=tuple(m["box_um"]),
                                     membrane_size=m["membrane_size_um"], growth=m["growth"],
                                     max_size=m["max_size_um"], order=1)
    assert abs(fem_field_cells(scene) / len(mesh.cells) - 1) < 0.10
    if n == 40:
        iga_shell = load_scene(ROOT / "scenes" / "electrodeformation.toml")
        assert fem_field_cells(iga_shell) < 0.5 * len(mesh.cells)


@pytest.mark.parametrize("resolution", [Resolution(3, 8, 3, 3, 3, 3.0, 1.0, 2), Resolution(2, 5, 2, 2, 2),
                                        Resolution(4, 3, 1, 1, 1, elements_offset=1)])
def test_the_iga_unknowns_bound_holds_and_is_off_by_at_most_one_element_row_in_u_and_v(resolution):
    membrane = rbc_octant(3, 24)[0]
    d = discretise(octant_patches(membrane, fluid_frame(membrane, (25.0, 25.0, 10.0))), resolution)
    n_u, n_v, n_w = (s.n for s in d.fluid.spaces)
    assert d.n_dof <= unknowns_bound(resolution) <= d.n_dof + (n_u + n_v + 2) * n_w


@pytest.mark.parametrize("scene, key", [("scenes/rbc_field.toml", "field_mesh.membrane_size_um=0.002"),
                                        ("scenes/rbc_field_iga.toml", "field_iga.elements_uv=2000")])
def test_a_field_too_big_for_the_memory_is_refused_by_its_key_before_it_is_built(scene, key, tmp_path):
    out = run(scene, "--set", key, "--out", str(tmp_path / "never"), timeout=60)
    assert_input_error(out, key.split("=")[0] + " = ", "field unknowns", "GB available")
    assert not (tmp_path / "never").exists()


def test_the_field_size_is_printed_before_the_first_solve():
    scene = load_scene(ROOT / "scenes" / "rbc_field_iga.toml")
    from coupling.budget import check_budget

    line = check_budget(scene, shell=False)
    # by hand, p = 3: the interior's 11 x 11 x 6 functions less 10 x 6 tied on u = 0 and 10 x 11 on w = 0 (556); the
    # fluid's 14 x 14 x 15 (8 + 1 elements and a C0 line in u and v; 8 elements and two C0 lines in w) less 13 x 15
    # (2745); the discretisation has 3106 (its C0 lines fall near breakpoints)
    assert line.startswith("[run] field (iga): up to 3301 unknowns; estimated ~"), line
    assert np.isfinite(float(line.split("~")[1].split()[0]))
