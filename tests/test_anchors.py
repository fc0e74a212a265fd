"""Membrane points anchored to the field mesh by their NURBS parameters (meshes.anchors): both sides' cells give
the same point, it lies on the NURBS surface to the mesh's geometric error, the pole is one point, anchors stay
valid as the mesh moves, and the traction sampled through them is as accurate as the search's and a smooth
(linear, noise-free) function of the control net."""
import functools

import numpy as np
import pytest

from meshes.anchors import anchor, chart
from meshes.domain import build_octant_domain
from meshes.moving import MeshMover, membrane_nodes
from meshes.simplex import shape_functions
from shell_iga.geometry import sphere_octant
from shell_iga.nurbs import closest_parameters

R = 3.91
RNG = np.random.default_rng(5)


@functools.lru_cache(maxsize=None)
def sphere_mesh(h):
    patch = sphere_octant(R, 2, 6)
    mesh = build_octant_domain(patch, (10.0, 10.0, 10.0), membrane_size=h, growth=0.3, max_size=3.0, order=2)
    nodes = membrane_nodes(mesh)
    return patch, mesh, nodes, closest_parameters(patch, mesh.points[nodes])


def anchored_points(mesh, anchors, side):
    """The physical points of the anchors on one side: the cell's P2 map at the reference coordinates."""
    corners, lam = anchors.corners[side], anchors.barycentric[side]
    cells = np.flatnonzero(np.ones(len(mesh.cells), bool))
    # find the cell of each anchor by its corners (every cell's corner set is unique)
    key = {tuple(sorted(c)): i for i, c in zip(cells, mesh.cells[:, :4])}
    index = np.array([key[tuple(sorted(c))] for c in corners])
    order = np.array([[list(c).index(k) for k in mesh.cells[i, :4]] for c, i in zip(corners, index)])
    X = np.take_along_axis(lam, order, axis=1)[:, 1:]  # barycentric over the cell's own corner order
    N, _ = shape_functions(3, 2, X)
    return np.einsum("qa,qai->qi", N, mesh.points[mesh.cells[index]])


def random_uv(n):
    return RNG.uniform(0.0, 1.0, size=(n, 2))


@pytest.mark.parametrize("h", [0.8, 0.4])
def test_anchored_points_agree_on_both_sides_and_lie_on_the_surface(h):
    patch, mesh, nodes, node_uv = sphere_mesh(h)
    uv = random_uv(300)
    anchors = anchor(mesh, nodes, node_uv, uv)
    inside, outside = anchored_points(mesh, anchors, 0), anchored_points(mesh, anchors, 1)
    assert np.abs(inside - outside).max() < 1e-12  # one face, two cells: the same point
    assert np.allclose(anchors.barycentric.sum(axis=2), 1.0)
    assert np.all(np.sum(anchors.barycentric == 0.0, axis=2) >= 1)  # on a face: no weight on the fourth corner
    # on the sphere to the P2 facets' geometric error (radius), near the NURBS point of those parameters
    assert np.abs(np.linalg.norm(inside, axis=1) - R).max() < 2e-3 * h ** 2
    assert np.linalg.norm(inside - patch.evaluate(uv[:, 0], uv[:, 1]), axis=1).max() < 0.03 * h ** 2


def test_the_pole_is_one_point_whatever_v():
    patch, mesh, nodes, node_uv = sphere_mesh(0.8)
    v = np.linspace(0.0, 1.0, 7)
    anchors = anchor(mesh, nodes, node_uv, np.column_stack([np.zeros_like(v), v]))
    points = anchored_points(mesh, anchors, 0)
    assert np.abs(points - points[0]).max() < 1e-12
    assert np.allclose(chart(np.column_stack([np.zeros_like(v), v])), 0.0)


def test_anchors_follow_a_moved_mesh():
    # a mesh moved onto the sphere of radius 1.05 R at the same node parameters: the same anchors are points of it
    patch, mesh, nodes, node_uv = sphere_mesh(0.8)
    uv = random_uv(200)
    anchors = anchor(mesh, nodes, node_uv, uv)
    bigger = patch.with_control_points(1.05 * patch.control_points)
    moved = MeshMover(mesh, nodes).move(bigger.evaluate(node_uv[:, 0], node_uv[:, 1]))
    points = anchored_points(moved, anchors, 1)
    assert np.abs(np.linalg.norm(points, axis=1) - 1.05 * R).max() < 2e-3 * 0.8 ** 2 * 1.05


def test_bad_node_parameters_are_refused():
    _, mesh, nodes, node_uv = sphere_mesh(0.8)
    with pytest.raises(ValueError, match="node_uv"):
        anchor(mesh, nodes[:-5], node_uv[:-5], random_uv(3))


# ---- the traction through anchors: accuracy and smoothness ------------------------------------------------------

@functools.lru_cache(maxsize=None)
def sphere_solver(h):
    from coupling.fields.fem import FieldSolver
    from coupling.model import membrane_patch
    from coupling.scene import load_scene
    from shell_iga.quadrature import gauss_quadrature

    scene = load_scene("scenes/sphere_field.toml", [f"field_mesh.membrane_size_um={h}",
                                                     "field_mesh.motion='move'"])
    surface, _ = membrane_patch(scene)
    return scene, surface, FieldSolver(scene, gauss_quadrature(surface))


def test_anchored_traction_is_as_accurate_as_the_search():
    from coupling.scheme import _sphere_errors
    from field_fem.traction import membrane_traction

    scene, surface, solver = sphere_solver(0.8)
    load = scene["electric"]["field_V_per_m"]
    field = solver.solve(surface, load)
    anchored = _sphere_errors(scene, load, field)
    search = membrane_traction(field.solution, field.points, field.normals)
    field.traction, field.jump = search["traction"], search["jump"]
    searched = _sphere_errors(scene, load, field)
    assert anchored["traction_rel_l2"] < 0.02
    assert anchored["traction_rel_l2"] < 1.05 * searched["traction_rel_l2"]
    assert anchored["jump_rel_l2"] < 1.05 * searched["jump_rel_l2"]


def test_anchored_traction_is_a_smooth_function_of_the_net():
    # the same moved mesh for nets perturbed by d and 2 d (1e-6 um): the traction changes linearly, 2:1, with no
    # floor of noise (a cell switch in a search would be a jump of the discretisation error's size, ~1e-3)
    scene, surface, solver = sphere_solver(0.8)
    load = scene["electric"]["field_V_per_m"]
    base = solver.solve(surface, load, step_start=True).traction
    d = 1e-6 * RNG.normal(size=surface.control_points.shape)
    change = [np.linalg.norm(solver.solve(surface.with_control_points(surface.control_points + k * d), load,
                                          step_start=False).traction - base) for k in (1.0, 2.0)]
    assert solver.counts["gmsh_meshes"] == 1
    assert change[0] > 0 and change[1] / change[0] == pytest.approx(2.0, rel=0.02)
    assert change[0] / np.linalg.norm(base) < 1e-4


def test_kept_anchors_sample_a_moved_mesh_as_anchors_made_afresh_on_it():
    # FieldSolver keeps the quadrature points' Anchors (cells, reference coordinates, bases) across the moves of a
    # gmsh mesh: nothing of the old points may stay in them, so the moved mesh's traction is bit for bit that of
    # anchors found afresh in the moved mesh
    from field_fem.traction import membrane_traction

    scene, surface, solver = sphere_solver(0.8)
    load = scene["electric"]["field_V_per_m"]
    solver.solve(surface, load, step_start=True)
    kept = solver.quadrature_anchors
    moved = surface.with_control_points(surface.control_points * 1.01)
    field = solver.solve(moved, load, step_start=False)
    assert solver.quadrature_anchors is kept and solver.counts["gmsh_meshes"] == 1
    afresh = membrane_traction(field.solution, field.points, field.normals, solver._anchors(None))
    assert np.array_equal(field.traction, afresh["traction"]) and np.array_equal(field.jump, afresh["jump"])


def test_sample_keeps_a_grids_anchors_while_the_mesh_only_moves():
    # FieldSolver.sample (the ParaView grid's traction, at every step) keeps the last grid's Anchors across the
    # moves of a gmsh mesh: the moved mesh's sample is bit for bit that of anchors found afresh in it; another grid
    # is anchored afresh
    from field_fem.traction import membrane_traction

    scene, surface, solver = sphere_solver(0.8)
    load = scene["electric"]["field_V_per_m"]
    grid, other = random_uv(50), random_uv(30)
    field = solver.solve(surface, load, step_start=True)
    solver.sample(field.solution, surface, grid)
    kept = solver.sample_anchors
    moved = surface.with_control_points(surface.control_points * 1.01)
    field = solver.solve(moved, load, step_start=False)
    sample = solver.sample(field.solution, moved, grid)
    assert solver.sample_anchors is kept and solver.counts["gmsh_meshes"] == 1
    points, normals = solver.membrane.sample_points(moved, grid)
    afresh = membrane_traction(field.solution, points, normals, solver._anchors(grid))
    assert np.array_equal(sample["traction"], afresh["traction"]) and np.array_equal(sample["jump"], afresh["jump"])
    points, normals = solver.membrane.sample_points(moved, other)
    assert np.array_equal(solver.sample(field.solution, moved, other)["traction"],
                          membrane_traction(field.solution, points, normals, solver._anchors(other))["traction"])
    assert solver.sample_anchors is not kept
