"""The coupled electro-deformation run on the triangle shell (discretization.method = "fem", issue 24 item 4): the
field mesh conforms to the shell's triangles, the shell's centroids are anchored in it, the tractions at rest
integrate to the IGA shell's force as the faceted membrane converges, the rest state stays at rest, and the coupled
run under mpirun converges and moves the cell as a positive dielectrophoretic field does."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import child_env
from mpi4py import MPI

from coupling.api import load_scene
from coupling.fields.factory import make_field_solver
from coupling.fields.membranes import TriangleMembrane
from coupling.materials import parameter_set
from coupling.scene import SceneError, typed
from coupling.scheme import CoupledRun, coupled_shell
from meshes.domain import CELL, FLUID, MEMBRANE
from meshes.moving import membrane_nodes
from meshes.triangulated import build_triangulated_domain
from shell_fem.element import bst_quadrature, meridian_directions
from shell_fem.mesh import octant_mesh, surface_map
from shell_fem.model import FemShellModel, triangulation_volume
from shell_iga.loads import traction_loads

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "electrodeformation.toml"
FEM_SHELL = ["discretization.method=fem", "discretization.fem_elements_per_edge=8"]
COARSE_FIELD = ["field_mesh.element='P1'", "field_mesh.geometry_order=1", "field_mesh.membrane_size_um=0.8",
                "field_mesh.max_size_um=5.0"]


@pytest.fixture(scope="module")
def octant():
    mesh = octant_mesh(8)
    X = mesh.with_ghosts(mesh.X)
    quad = bst_quadrature(X, mesh.patches, meridian_directions(mesh.X[mesh.triangles].mean(axis=1),
                                                               surface_map("rbc", 3.91)))
    return mesh, quad, build_triangulated_domain(mesh.X, mesh.triangles, membrane_size=0.8, max_size=5.0, order=2)


def _tet_volumes(points, cells):
    x = points[cells[:, :4]]
    return np.einsum("ci,ci->c", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6.0


def test_the_field_mesh_conforms_to_the_shell_triangles(octant):
    mesh, _, domain = octant
    n = mesh.n_nodes
    assert np.array_equal(domain.points[:n], mesh.X)  # the shell's nodes first, unmoved
    facets = domain.facets[domain.facet_tags == MEMBRANE]
    assert sorted(map(tuple, np.sort(facets[:, :3], axis=1))) == sorted(map(tuple, np.sort(mesh.triangles, axis=1)))
    # order 2: the membrane's mid-edge nodes at the midpoints of the flat triangles' edges (the faceted shell)
    for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        mid = 0.5 * (domain.points[facets[:, i]] + domain.points[facets[:, j]])
        assert np.abs(domain.points[facets[:, 3 + k]] - mid).max() < 1e-12
    # the cell's tetrahedra fill the polyhedron the triangles and the symmetry planes enclose (eq. 8, divergence
    # theorem: the planes through the origin add nothing), the two regions the box
    volume = np.abs(_tet_volumes(domain.points, domain.cells))
    enclosed = triangulation_volume(mesh.X, mesh.triangles)[0]
    assert volume[domain.cell_tags == CELL].sum() == pytest.approx(enclosed, rel=1e-12)
    assert volume.sum() == pytest.approx(25.0 * 25.0 * 10.0, rel=1e-12)


def test_the_shell_centroids_are_anchored_on_both_sides_of_their_facet(octant):
    mesh, quad, domain = octant
    membrane = TriangleMembrane(quad)
    nodes = membrane_nodes(domain)
    parameters = membrane.parameters(mesh.X, domain, nodes)
    # a membrane node of the mesh is where its parameters put it on the shell: the mover's targets at rest
    assert np.abs(membrane.targets(mesh.X, parameters) - domain.points[nodes]).max() < 1e-12
    centroids, normals, area = membrane.quadrature_points(mesh.X)
    assert area.sum() == pytest.approx(quad.weight.sum(), rel=1e-13)  # at rest a w is the reference area
    for side, tag in zip(membrane.quadrature_anchors(domain, nodes, parameters), (CELL, FLUID)):
        corners, weights = side
        assert np.allclose(weights.sum(axis=1), 1.0) and np.count_nonzero(weights, axis=1).max() == 3
        assert np.abs(np.einsum("nk,nki->ni", weights, domain.points[corners]) - centroids).max() < 1e-12
        cell = {tuple(sorted(c)): t for c, t in zip(domain.cells[:, :4], domain.cell_tags)}
        assert {cell[tuple(sorted(c))] for c in corners} == {tag}


def _rest_force(sets):
    scene = typed(load_scene(SCENE, ["field_mesh.membrane_size_um=0.4"] + sets))
    model = coupled_shell(scene)[0]
    field = make_field_solver(scene, model.quad, MPI.COMM_SELF).solve(model.current_surface(np.zeros(model.n_dof)),
                                                                       2.0)
    return field.force_z_half()


def _fem_shell(n):
    return ["discretization.method=fem", f"discretization.fem_elements_per_edge={n}"]


# The half-cell z-force on the cell at rest at 2 V, P2 field at 0.4 um: on the faceted membrane it tends to the IGA
# shell's at the second order of the facets' geometric error (measured: -2.0 %, -0.50 %, -0.24 %, -0.09 % at n = 8,
# 16, 24, 48; the n = 8 -> 16 errors' ratio 3.98; the faceted area is 1.6 % / 0.42 % short of the patch's).
def test_the_tractions_at_rest_integrate_to_the_iga_shells_force():
    assert abs(_rest_force(_fem_shell(16)) / _rest_force([]) - 1.0) < 6e-3


@pytest.mark.slow
def test_the_rest_force_converges_to_the_iga_shells_at_the_second_order():
    iga = _rest_force([])
    coarse, fine = (_rest_force(_fem_shell(n)) / iga - 1.0 for n in (8, 16))
    assert abs(coarse / fine) > 3.0  # order > 1.58 in h


def test_the_rest_state_stays_at_rest():
    """At 0 V the field exerts no traction and the reference is stress-free: the fixed point accepts the rest state
    at its first iteration, unmoved."""
    run = CoupledRun(load_scene(SCENE, FEM_SHELL + COARSE_FIELD), MPI.COMM_SELF)
    a = np.zeros(run.model.n_dof)
    fp = run.fixed_point(0.0, a)
    assert fp.converged and fp.iterations == 1 and fp.changes[0] < 1e-12
    assert np.abs(fp.field.traction).max() == 0.0 and np.abs(fp.a).max() < 1e-12


def test_the_scene_keys_of_the_coupled_fem_shell():
    s = load_scene(SCENE, ["discretization.method=fem"])
    assert s["discretization"]["fem_elements_per_edge"] >= 2
    # with the IGA field the nodes are fitted by a NURBS patch (coupling.fields.fitted, tests/test_membrane_fit.py)
    assert load_scene(ROOT / "scenes" / "electrodeformation_iga.toml",
                      ["discretization.method=fem"])["electric"]["method"] == "iga"
    with pytest.raises(SceneError, match=r"discretization\.method = 'fem'"):
        load_scene(ROOT / "scenes" / "rbc_field.toml", ["discretization.method=fem"])


def _coupled(folder, sets, scene=SCENE):
    command = ["mpirun", "-n", "2", sys.executable, "-m", "coupling.run", str(scene), "--out", str(folder), "--quiet",
               *[a for s in sets for a in ("--set", s)]]
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=child_env(OPENBLAS_NUM_THREADS="1"),
                         timeout=900)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return json.loads((Path(folder) / "results.json").read_text())


@pytest.mark.mpi
def test_the_coarse_coupled_run_on_the_triangle_shell(tmp_path):
    results = _coupled(tmp_path, FEM_SHELL + COARSE_FIELD + ["electric.steps=2", "electric.voltage_V=1.2"])
    assert results["mechanics"]["method"] == "fem" and results["mechanics"]["n_nodes"] == 45
    s = results["steps"]
    assert [x["load"] for x in s] == [0.6, 1.2]
    for x in s:
        assert x["fixed_point_criterion"] == "control_net" and x["fixed_point_changes"][-1] < 1e-3
        assert x["gmsh_meshes"] + x["moved_meshes"] == x["fixed_point_iterations"] + x["spring_probes"]
    # positive DEP pulls the cell apart along z: axial grows, the cross-section shrinks, the pull grows with V^2
    rest = results["rest"]
    assert rest["axial_um"] < s[0]["axial_um"] < s[1]["axial_um"]
    assert rest["transverse_um"] > s[0]["transverse_um"] > s[1]["transverse_um"]
    assert 0 < s[0]["force_z_half_pN"] < s[1]["force_z_half_pN"]
    # the volume penalty holds the enclosed volume (eq. 8 on the triangles) as it does on the IGA shell
    assert abs(s[1]["volume_change"]) < 1e-2
    for name in ("membrane_002.csv", "potential_002.vtu", "cell.pvd", "history.csv", "surfaces/cell_002.vtu"):
        assert (tmp_path / name).exists(), name


# The IGA shell's 2 V state (p = 3, 24 x 24; the FEM field P2 at 0.4 um, the scene's default): docs/table4.md,
# row t4_fem_P2_h0.4, measured 2026-12-20 (axial, transverse, polar [um], half-cell force [pN]).
IGA_SHELL_2V = {"axial_um": 12.3464, "transverse_um": 5.4566, "polar_um": 2.5134, "force_z_half_pN": 152.33}


@pytest.mark.slow
@pytest.mark.mpi
def test_the_2v_state_on_the_triangle_shell_is_the_iga_shells(tmp_path):
    """Acceptance of issue 24 item 4: the coupled 2 V state of scenes/electrodeformation_fem_shell.toml (n = 32, 16
    steps, the FEM field P2 at 0.4 um) within 1 % of the IGA shell's (measured 0.32 %); 9 minutes at load 10-15."""
    results = _coupled(tmp_path, [], ROOT / "scenes" / "electrodeformation_fem_shell.toml")
    final = results["steps"][-1]
    assert final["load"] == 2.0
    for key, value in IGA_SHELL_2V.items():
        assert abs(final[key] / value - 1.0) < 0.01, (key, final[key], value)


def test_the_fem_shell_scene_is_the_fem_field_scene_on_the_triangle_shell():
    twin = load_scene(ROOT / "scenes" / "electrodeformation_fem_shell.toml")
    fem = load_scene(SCENE, ["discretization.method=fem", "discretization.fem_elements_per_edge=32"])
    assert twin["discretization"]["method"] == "fem" and twin["discretization"]["fem_elements_per_edge"] == 32
    for s in (twin, fem):
        s.pop("scene")
    assert twin == fem


def test_the_centroid_tractions_do_the_work_of_the_linear_triangles(octant):
    """traction_loads on the BST quadrature, as the fixed point calls it: for a traction constant on each triangle,
    q . u = int f . u_h dGamma exactly for any nodal displacement u (u_h linear on the flat triangles), the ghosts
    get nothing, and the triangle shell takes the loads over nodes and ghosts as over the nodes."""
    mesh, quad, _ = octant
    rng = np.random.default_rng(24)
    f = rng.normal(size=(len(mesh.triangles), 3))
    q = traction_loads(quad, mesh.with_ghosts(mesh.X), f).reshape(-1, 3)
    assert np.abs(q[mesh.n_nodes:]).max() == 0.0
    u = rng.normal(size=(mesh.n_nodes, 3))
    P = mesh.X[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    work = np.einsum("tk,tk,t->", f, u[mesh.triangles].mean(axis=1), area)
    assert np.einsum("nk,nk->", q[:mesh.n_nodes], u) == pytest.approx(work, rel=1e-13)
    model = FemShellModel(mesh, "rbc", 3.91, parameter_set({"parameter_set": "set1"}))
    a = model.with_load_pattern(q.ravel()).reduced_load
    assert np.array_equal(a, model.with_load_pattern(q[:mesh.n_nodes].ravel()).reduced_load)
    # the drag lumps each node's third of its triangles' area onto its free components
    free = (mesh.lattice != 0).sum(axis=1)
    assert model.drag_matrix().diagonal().sum() == pytest.approx(model.lumped_area() @ free, rel=1e-13)


@pytest.mark.parametrize("solver", ["gamg", "kept-lu"])
def test_a_resumed_triangle_shell_run_ends_where_the_uninterrupted_one_ends(tmp_path, solver):
    # One rank: a run stopped after its first step and resumed ends on the uninterrupted run's state. Under GAMG it
    # ended 3e-11 off (relative) before each fresh solve got a new KSP (a set-up on a used one differs) and the
    # convergence history was reset per solve (it summed every solve's, and the reuse rule compared those rates).
    # Now equal bit for bit on an idle machine (14 of 15 tries); under the whole suite's load the two ended 2e-15
    # apart in both cases (source not traced), so 1e-12 is asserted: 30x below the defect, 500x above the noise.
    sets = FEM_SHELL + ["electric.steps=3", "electric.voltage_V=1.2", "field_mesh.element='P2'",
                        "field_mesh.geometry_order=2", "field_mesh.membrane_size_um=0.8", "field_mesh.max_size_um=5.0",
                        f"field_mesh.solver={solver}"]
    args = [a for s in sets for a in ("--set", s)]
    env = child_env(OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")

    def run(*extra, check=True):
        done = subprocess.run([sys.executable, "-m", "coupling.run", *extra, "--quiet"], capture_output=True,
                              text=True, cwd=ROOT, env=env, timeout=600)
        assert not check or done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]

    run(str(SCENE), *args, "--out", str(tmp_path / "full"))
    run(str(SCENE), *args, "--out", str(tmp_path / "part"), "--stop-after", "1")
    run("--resume", str(tmp_path / "part"))
    full, part = (json.loads((tmp_path / name / "results.json").read_text())["steps"] for name in ("full", "part"))
    assert [x["load"] for x in part] == [x["load"] for x in full] and len(full) == 3
    for key in ("axial_um", "transverse_um", "polar_um", "force_z_half_pN"):
        assert part[-1][key] == pytest.approx(full[-1][key], rel=1e-12, abs=0), key
