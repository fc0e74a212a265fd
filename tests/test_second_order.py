"""The membrane's mid-edge nodes placed by meshes.second_order are gmsh's setOrder(2) nodes: on the red cell's patch
the same mesh to round-off, and on the sphere the rule's own truths (face nodes on the sphere, trace nodes at equal
arc length, i.e. equal angle, from their edge's ends)."""
import numpy as np
import pytest

import meshes.domain as domain
from coupling.api import load_scene
from coupling.model import membrane_patch
from meshes.domain import MEMBRANE, build_octant_domain
from shell_iga.geometry import sphere_octant
from shell_iga.nurbs import closest_parameters

BOX = (25.0, 25.0, 10.0)


def closest_points(patch):
    """The projection the FEM field's NURBS membrane hands to gmsh's meshing (coupling.fields.membranes)."""
    def project(control_points, x):
        surface = patch.with_control_points(control_points)
        uv = closest_parameters(surface, x)
        return surface.evaluate(uv[:, 0], uv[:, 1]), uv
    return project


def build(patch, own, monkeypatch, **kwargs):
    """The domain with (own) or without the module's placement; how many times it placed the membrane's nodes."""
    calls = []
    with monkeypatch.context() as m:
        def counted(face, project, place=domain.curve_membrane):
            calls.append(face)
            return place(face, project)
        m.setattr(domain, "curve_membrane", counted)
        mesh = build_octant_domain(patch, BOX, order=2, project=closest_points(patch) if own else None, **kwargs)
    return mesh, len(calls)


def test_the_red_cells_mesh_is_gmshs_to_round_off(monkeypatch):
    patch, _ = membrane_patch(load_scene("scenes/electrodeformation.toml"))
    gmsh_mesh, by_gmsh = build(patch, False, monkeypatch, membrane_size=0.8)
    own, placed = build(patch, True, monkeypatch, membrane_size=0.8)
    assert (by_gmsh, placed) == (0, 1)  # the membrane's nodes were placed here, not by gmsh
    for key in ("cells", "cell_tags", "facets", "facet_tags"):
        assert np.array_equal(getattr(own, key), getattr(gmsh_mesh, key))
    assert np.abs(own.points - gmsh_mesh.points).max() < 1e-12  # measured 5e-14 .. 2e-13 um on the run's meshes
    assert own.stats.min_jacobian_ratio == pytest.approx(gmsh_mesh.stats.min_jacobian_ratio, abs=1e-12)


def test_sphere_nodes_on_the_sphere_and_trace_nodes_at_equal_angles(monkeypatch):
    radius = 4.0
    mesh, placed = build(sphere_octant(radius, 2, 3), True, monkeypatch, membrane_size=0.8)
    assert placed == 1
    facets = mesh.facets[mesh.facet_tags == MEMBRANE]
    mids = np.unique(facets[:, 3:])
    assert np.abs(np.linalg.norm(mesh.points[mids], axis=1) - radius).max() < 1e-12
    # trace edges: both ends and the mid node on one symmetry plane (x = 0, y = 0 or z = 0), on a great circle
    traces = 0
    for axis in range(3):
        for (a, b), m in zip(facets[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), facets[:, 3:].reshape(-1)):
            ends = mesh.points[[a, m, b]]
            if np.abs(ends[:, axis]).max() > 1e-12:
                continue
            u, traces = ends / radius, traces + 1
            assert np.arccos(np.clip(u[0] @ u[1], -1, 1)) == pytest.approx(np.arccos(np.clip(u[1] @ u[2], -1, 1)),
                                                                          rel=1e-8, abs=1e-12)
    assert traces > 20
