"""The conforming octant domain (Sec. 3.1, Fig. 7): exact sphere volumes and areas with measured convergence rates,
tags, conformity across the membrane, node placement on the CAD surface, quality refusal, and the P1/P2 simplex
helpers the measurements rest on."""

from dataclasses import dataclass, replace
from types import SimpleNamespace
from math import factorial
from pathlib import Path

import gmsh
import numpy as np
import pytest

from meshes.domain import (CELL, FACET_TAGS, FLUID, MEMBRANE, OUTER_X, OUTER_Y, SYM_X, SYM_Y, SYM_Z, TOP,
                           build_octant_domain)
from meshes.moving import MeshMover, membrane_nodes
from meshes.quality import MeshQualityError, check_quality, det3, jacobian_ratio, mean_ratio
from meshes.simplex import (collapsed_gauss, map_to_cells, shape_functions, tetrahedron_volumes, triangle_areas)
from meshes.traces import polyline_self_intersects

ROOT_SCENES = Path(__file__).resolve().parent.parent / "scenes"

R = 4.0
BOX = (25.0, 25.0, 10.0)


@dataclass(frozen=True)
class Patch:
    degree: tuple
    knots: tuple
    control_points: np.ndarray
    weights: np.ndarray


def sphere_patch(radius=R):
    """Exact rational (2, 2) sphere octant: quarter-circle meridian (x, r) swept by the quarter circle (c, s)."""
    w = np.array([1.0, np.sqrt(0.5), 1.0])
    meridian = [(radius, 0.0), (radius, radius), (0.0, radius)]
    circle = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    points = np.array([[(x, r * c, r * s) for c, s in circle] for x, r in meridian])
    knots = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    return Patch((2, 2), (knots, knots), points, np.outer(w, w))


def octant_volume(a, b, c):
    return np.pi * a * b * c / 6.0


@pytest.fixture(scope="module")
def spheres():
    """Sphere-octant domains by (order, membrane_size)."""
    return {(order, h): build_octant_domain(sphere_patch(), BOX, membrane_size=h, order=order)
            for order in (1, 2) for h in (0.8, 0.4, 0.2)}


def part_volumes(mesh):
    volumes = tetrahedron_volumes(mesh.points, mesh.cells)
    return volumes[mesh.cell_tags == CELL].sum(), volumes[mesh.cell_tags == FLUID].sum()


def membrane_area(mesh):
    return triangle_areas(mesh.points, mesh.facets[mesh.facet_tags == MEMBRANE]).sum()


def rate(hs, errors):
    return np.polyfit(np.log(hs), np.log(errors), 1)[0]


# --- exact geometry ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("order", [1, 2])
def test_fluid_is_box_minus_cell(spheres, order):
    cell, fluid = part_volumes(spheres[(order, 0.4)])
    assert cell + fluid == pytest.approx(np.prod(BOX), rel=1e-12)
    assert cell > 0.0 and fluid > 0.0


def test_second_order_cell_volume_and_area(spheres):
    mesh = spheres[(2, 0.8)]
    assert part_volumes(mesh)[0] == pytest.approx(octant_volume(R, R, R), rel=1e-3)
    assert membrane_area(mesh) == pytest.approx(4.0 * np.pi * R**2 / 8.0, rel=1e-3)


@pytest.mark.parametrize("order, min_rate", [(1, 1.7), (2, 3.0)])
def test_volume_and_area_convergence_rates(spheres, order, min_rate):
    """Straight facets cut chords of depth O(h^2); curved P2 facets leave O(h^3) (volume and area gain one more)."""
    hs = np.array([0.8, 0.4, 0.2])
    volume_error = [abs(part_volumes(spheres[(order, h)])[0] / octant_volume(R, R, R) - 1.0) for h in hs]
    area_error = [abs(membrane_area(spheres[(order, h)]) / (np.pi * R**2 / 2.0) - 1.0) for h in hs]
    assert rate(hs, volume_error) > min_rate
    assert rate(hs, area_error) > min_rate


def test_membrane_nodes_on_sphere_and_facets_closer_at_order_two(spheres):
    """Every node sits on the CAD surface; between nodes a P1 facet sags by ~h^2 / 8R, a P2 facet far less."""
    sag = {}
    for order in (1, 2):
        mesh = spheres[(order, 0.4)]
        facets = mesh.facets[mesh.facet_tags == MEMBRANE]
        assert np.abs(np.linalg.norm(mesh.points[np.unique(facets)], axis=1) - R).max() < 1e-6 * R
        xi, _ = collapsed_gauss(2, 4)
        sag[order] = np.abs(np.linalg.norm(map_to_cells(mesh.points, facets, xi), axis=-1) - R).max()
    corners = spheres[(1, 0.4)].points[spheres[(1, 0.4)].facets[spheres[(1, 0.4)].facet_tags == MEMBRANE]]
    longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max()
    assert sag[1] < longest**2 / (4.0 * R)
    assert sag[2] < 0.05 * sag[1]


@pytest.mark.parametrize("order", [1, 2])
def test_planar_facets_lie_on_their_planes(spheres, order):
    mesh = spheres[(order, 0.8)]
    planes = {SYM_X: (0, 0.0), SYM_Y: (1, 0.0), SYM_Z: (2, 0.0), OUTER_X: (0, BOX[0]), OUTER_Y: (1, BOX[1]),
              TOP: (2, BOX[2])}
    for tag, (axis, value) in planes.items():
        nodes = np.unique(mesh.facets[mesh.facet_tags == tag])
        assert np.abs(mesh.points[nodes, axis] - value).max() < 1e-9 * max(BOX)
        area = triangle_areas(mesh.points, mesh.facets[mesh.facet_tags == tag]).sum()
        side = np.prod([BOX[k] for k in range(3) if k != axis])
        # On a symmetry plane the cell-side and fluid-side facets share the membrane trace: together exact.
        assert area == pytest.approx(side, rel=1e-9)


# --- tags and conformity ----------------------------------------------------------------------------------------

def test_every_tag_present_and_arrays_consistent(spheres):
    for (order, _), mesh in spheres.items():
        assert set(np.unique(mesh.facet_tags)) == set(FACET_TAGS)
        assert set(np.unique(mesh.cell_tags)) == {CELL, FLUID}
        assert mesh.cells.shape[1] == (4 if order == 1 else 10)
        assert mesh.facets.shape[1] == (3 if order == 1 else 6)
        assert mesh.order == order and mesh.stats.n_cells == len(mesh.cells)
        assert np.array_equal(np.unique(mesh.cells), np.arange(len(mesh.points)))


# Local faces of a gmsh tetrahedron as (corners, mid-edge nodes) in the node order of its facets.
TET_FACES = (((0, 1, 2), (4, 5, 6)), ((0, 1, 3), (4, 9, 7)), ((0, 2, 3), (6, 8, 7)), ((1, 2, 3), (5, 8, 9)))


def tet_faces(cells):
    """All faces of the cells, every node of the face (corners and mid-edge), as sorted rows."""
    n_corner = 3 if cells.shape[1] == 4 else 6
    faces = [cells[:, list(corner + mid)[:n_corner]] for corner, mid in TET_FACES]
    return np.sort(np.vstack(faces), axis=1), np.tile(np.arange(len(cells)), 4)


@pytest.mark.parametrize("order", [1, 2])
def test_membrane_is_shared_by_one_cell_and_one_fluid_tet(spheres, order):
    """Conformity: each membrane facet (all its nodes) is a face of exactly one CELL and one FLUID tetrahedron;
    the other tagged facets are exactly the faces that belong to a single tetrahedron."""
    mesh = spheres[(order, 0.4)]
    faces, owner = tet_faces(mesh.cells)
    facets = np.sort(mesh.facets, axis=1)
    keys, inverse, counts = np.unique(np.vstack([faces, facets]), axis=0, return_inverse=True, return_counts=True)
    face_key, facet_key = inverse[:len(faces)], inverse[len(faces):]
    n_cell = np.bincount(face_key[mesh.cell_tags[owner] == CELL], minlength=len(keys))
    n_fluid = np.bincount(face_key[mesh.cell_tags[owner] == FLUID], minlength=len(keys))
    membrane = facet_key[mesh.facet_tags == MEMBRANE]
    assert np.all(n_cell[membrane] == 1) and np.all(n_fluid[membrane] == 1)
    assert np.count_nonzero((n_cell == 1) & (n_fluid == 1)) == len(membrane)
    boundary = np.flatnonzero(n_cell + n_fluid == 1)
    assert np.array_equal(np.sort(facet_key[mesh.facet_tags != MEMBRANE]), boundary)
    assert len(np.unique(facet_key)) == len(facets)


@pytest.mark.parametrize("order", [1, 2])
def test_cells_positively_oriented(spheres, order):
    mesh = spheres[(order, 0.4)]
    assert tetrahedron_volumes(mesh.points, mesh.cells).min() > 0.0
    assert mesh.stats.min_quality > 0.1 and mesh.stats.min_jacobian_ratio > 0.0


def test_membrane_edges_follow_requested_size(spheres):
    for h in (0.8, 0.4, 0.2):
        mesh = spheres[(1, h)]
        corners = mesh.points[mesh.facets[mesh.facet_tags == MEMBRANE]]
        edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1)
        assert 0.7 * h < edges.mean() < 1.3 * h


def test_cell_size_grows_linearly_away_from_membrane(spheres):
    """Mean tet edge / h(d), h(d) = min(h + growth d, max_size), is the same O(1) factor at every distance d."""
    mesh, h, growth, max_size = spheres[(1, 0.4)], 0.4, 0.3, 4.0  # the build_octant_domain defaults
    corners = mesh.points[mesh.cells]
    i, j = np.triu_indices(4, 1)
    edge = np.linalg.norm(corners[:, i] - corners[:, j], axis=-1).mean(axis=1)
    d = np.abs(np.linalg.norm(corners.mean(axis=1), axis=1) - R)
    ratio = edge / np.minimum(h + growth * d, max_size)
    medians = [np.median(ratio[(d >= lo) & (d < hi)]) for lo, hi in [(0, 0.5), (0.5, 2), (2, 5), (5, 10), (10, 40)]]
    assert 0.8 < min(medians) and max(medians) < 1.6 and max(medians) / min(medians) < 1.2


# --- deformed cells and repeated use ----------------------------------------------------------------------------

@pytest.mark.parametrize("axes", [(1.0, 4.0, 6.5), (1.2, 4.8, 6.5)])
def test_stretched_cell_meshes_with_exact_ellipsoid_volume(axes):
    """A deformed RBC (half-thickness ~1 um, axial half-length 6.5 um): the scaled sphere is an exact ellipsoid."""
    patch = sphere_patch(1.0)
    patch = replace(patch, control_points=patch.control_points * np.array(axes))
    mesh = build_octant_domain(patch, BOX, membrane_size=0.5, order=2)
    assert part_volumes(mesh)[0] == pytest.approx(octant_volume(*axes), rel=1e-3)
    assert mesh.stats.min_jacobian_ratio > 0.0


def test_round_off_off_the_symmetry_planes_is_tolerated():
    patch = sphere_patch()
    noise = np.random.default_rng(1).uniform(-1e-12, 1e-12, patch.control_points.shape)
    noisy = replace(patch, control_points=np.where(patch.control_points == 0.0, noise, patch.control_points))
    mesh = build_octant_domain(noisy, BOX, membrane_size=1.0, order=1)
    assert set(np.unique(mesh.facet_tags)) == set(FACET_TAGS)


def test_repeated_calls_give_the_same_mesh(spheres):
    again = build_octant_domain(sphere_patch(), BOX, membrane_size=0.8, order=2)
    first = spheres[(2, 0.8)]
    assert np.array_equal(again.cells, first.cells) and np.allclose(again.points, first.points, rtol=0, atol=1e-12)


def test_writes_msh_with_physical_groups(tmp_path):
    path = tmp_path / "octant.msh"
    build_octant_domain(sphere_patch(), BOX, membrane_size=1.0, order=1, msh_path=path)
    gmsh.initialize(readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
        groups = {tag for _, tag in gmsh.model.getPhysicalGroups()}
    finally:
        gmsh.finalize()
    assert groups == set(FACET_TAGS) | {CELL, FLUID}


# --- refusal ----------------------------------------------------------------------------------------------------

def self_intersecting_patch():
    """A cubic meridian that loops over itself, swept about x: the revolved surface cuts through itself."""
    meridian = [(1.0, 0.0), (8.0, 6.0), (6.0, 0.0), (0.0, 3.0)]
    circle = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    points = np.array([[(x, r * c, r * s) for c, s in circle] for x, r in meridian])
    w = np.array([1.0, np.sqrt(0.5), 1.0])
    knots_u, knots_v = np.r_[0.0, 0, 0, 0, 1, 1, 1, 1], np.r_[0.0, 0, 0, 1, 1, 1]
    return Patch((3, 2), (knots_u, knots_v), points, np.outer(np.ones(4), w))


def test_polyline_self_intersection():
    t = np.linspace(0.0, 2.0 * np.pi, 201)
    assert not polyline_self_intersects(np.column_stack([np.cos(t), np.sin(t)]))  # a closed circle is simple
    assert not polyline_self_intersects(np.column_stack([np.cos(t / 4), np.sin(t / 4)]))
    s = t + 0.01  # the figure eight crosses between samples
    assert polyline_self_intersects(np.column_stack([np.sin(s), np.sin(2.0 * s)]))
    assert polyline_self_intersects(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, -1.0]]))


def test_polyline_self_intersection_is_the_pairwise_crossing_test():
    # the broadcast tables against segment pairs one at a time (a proper crossing: each segment's ends strictly on
    # both sides of the other's line), on random walks that cross themselves or not, open and closed
    def crosses(p, q, r, s):
        def side(u, v, w):
            return np.sign((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))
        return side(p, q, r) * side(p, q, s) < 0 and side(r, s, p) * side(r, s, q) < 0

    rng = np.random.default_rng(21)
    seen = set()
    for k in range(60):
        points = np.cumsum(rng.normal(size=(int(rng.integers(3, 12)), 2)), axis=0)
        if k % 3 == 0:
            points = np.vstack([points, points[:1]])
        n = len(points) - 1
        closed = np.array_equal(points[0], points[-1])
        expected = any(crosses(points[i], points[i + 1], points[j], points[j + 1])
                       for i in range(n) for j in range(i + 2, n) if not (closed and i == 0 and j == n - 1))
        assert polyline_self_intersects(points) == expected, points
        seen.add(expected)
    assert seen == {True, False}


def test_refuses_a_self_intersecting_patch():
    with pytest.raises(MeshQualityError, match="crosses itself"):
        build_octant_domain(self_intersecting_patch(), BOX, membrane_size=0.8, order=1)


def test_refuses_a_patch_that_does_not_close_the_octant():
    patch = sphere_patch()
    lifted = replace(patch, control_points=patch.control_points + np.array([1.0, 0.0, 0.0]))
    with pytest.raises(MeshQualityError, match="close the octant"):
        build_octant_domain(lifted, BOX, membrane_size=0.8, order=1)


def test_refuses_cells_below_min_quality():
    with pytest.raises(MeshQualityError, match="min_quality"):
        build_octant_domain(sphere_patch(), BOX, membrane_size=0.8, order=1, min_quality=0.9)


def test_check_quality_refuses_inverted_cells():
    with pytest.raises(MeshQualityError, match="inverted"):
        check_quality(np.array([0.5, -0.1]), np.ones(2), 0.0)
    with pytest.raises(MeshQualityError, match="inverted"):
        check_quality(np.array([0.5, 0.5]), np.array([1.0, -0.2]), 0.0)
    check_quality(np.array([0.5, 0.3]), np.array([1.0, 0.2]), 0.1)


@pytest.mark.parametrize("kwargs, name", [
    (dict(box=(25.0, -1.0, 10.0)), "box"), (dict(order=3), "order"), (dict(growth=0.0), "growth"),
    (dict(membrane_size=5.0, max_size=4.0), "membrane_size"), (dict(min_quality=1.0), "min_quality"),
    (dict(box=(25.0, 25.0, 3.0)), "control points"),
])
def test_bad_arguments_raise_value_error(kwargs, name):
    with pytest.raises(ValueError, match=name):
        build_octant_domain(sphere_patch(), **kwargs)


@pytest.mark.parametrize("mutate, name", [
    (lambda p: replace(p, weights=-p.weights), "weights"),
    (lambda p: replace(p, knots=(np.r_[0.0, 0, 0.5, 1, 1, 1], p.knots[1])), "knots"),
    (lambda p: replace(p, control_points=p.control_points[:2]), "control_points"),
])
def test_bad_patch_raises_value_error(mutate, name):
    with pytest.raises(ValueError, match=name):
        build_octant_domain(mutate(sphere_patch()))


# --- P1/P2 simplices and quality measures -----------------------------------------------------------------------

@pytest.mark.parametrize("element_type, dim, order", [(2, 2, 1), (9, 2, 2), (4, 3, 1), (11, 3, 2)])
def test_shape_functions_are_lagrange_at_gmsh_nodes(element_type, dim, order):
    """Kronecker property at the reference nodes gmsh itself reports: the node order matches gmsh's."""
    gmsh.initialize(readConfigFiles=False)
    try:
        nodes = gmsh.model.mesh.getElementProperties(element_type)[4].reshape(-1, dim)
    finally:
        gmsh.finalize()
    N, dN = shape_functions(dim, order, nodes)
    assert np.allclose(N, np.eye(len(nodes)), atol=1e-14)
    xi = np.random.default_rng(0).random((5, dim)) / dim
    N, dN = shape_functions(dim, order, xi)
    assert np.allclose(N.sum(axis=1), 1.0) and np.allclose(dN.sum(axis=1), 0.0)
    step = 1e-6
    for k in range(dim):
        e = np.eye(dim)[k] * step
        fd = (shape_functions(dim, order, xi + e)[0] - shape_functions(dim, order, xi - e)[0]) / (2 * step)
        assert np.allclose(dN[:, :, k], fd, atol=1e-8)


@pytest.mark.parametrize("dim", [2, 3])
def test_collapsed_gauss_integrates_monomials_exactly(dim):
    """int x^a y^b (z^c) over the reference simplex = a! b! (c!) / (a + b (+ c) + dim)!, to degree 2n - dim."""
    n = 4
    xi, w = collapsed_gauss(dim, n)
    for powers in np.ndindex(*([2 * n - dim + 1] * dim)):
        if sum(powers) > 2 * n - dim:
            continue
        exact = np.prod([factorial(p) for p in powers]) / factorial(sum(powers) + dim)
        assert w @ np.prod(xi ** np.array(powers), axis=1) == pytest.approx(exact, rel=1e-13)


def test_curved_tet_volume_matches_a_known_quadratic_map():
    """x -> x + eps (y z, 0, 0) on the unit tet is reproduced exactly by P2; det J = 1 + 0 so the volume stays 1/6
    while x -> (x + eps x^2, y, z) has volume 1/6 + eps/12 (int 2x = 2 * 1/24)."""
    gmsh.initialize(readConfigFiles=False)
    try:
        ref = gmsh.model.mesh.getElementProperties(11)[4].reshape(-1, 3)
    finally:
        gmsh.finalize()
    eps = 0.3
    bent = ref + eps * np.column_stack([ref[:, 0] ** 2, 0 * ref[:, 0], 0 * ref[:, 0]])
    cells = np.arange(10)[None]
    assert tetrahedron_volumes(bent, cells)[0] == pytest.approx(1 / 6 + eps / 12, rel=1e-13)
    sheared = ref + eps * np.column_stack([ref[:, 1] * ref[:, 2], 0 * ref[:, 0], 0 * ref[:, 0]])
    assert tetrahedron_volumes(sheared, cells)[0] == pytest.approx(1 / 6, rel=1e-13)
    assert jacobian_ratio(ref, cells)[0] == pytest.approx(1.0)
    folded = ref.copy()
    folded[4] = [1.5, 0.0, 0.0]  # mid-edge node pushed past the far vertex: det J < 0 near vertex 1
    assert jacobian_ratio(folded, cells)[0] < 0.0


def test_mean_ratio_regular_flat_and_inverted():
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    cell = np.array([[0, 1, 2, 3]])
    sign = np.sign(np.linalg.det(regular[1:] - regular[0]))
    assert mean_ratio(regular, cell)[0] == pytest.approx(sign)
    assert mean_ratio(regular, cell[:, [1, 0, 2, 3]])[0] == pytest.approx(-sign)
    flat = regular.copy()
    flat[3] = (flat[0] + flat[1] + flat[2]) / 3.0
    assert abs(mean_ratio(flat, cell)[0]) < 1e-9  # (3V)^(2/3) of a round-off volume


def test_det3_is_the_determinant():
    # the triple product against LU (np.linalg.det), with the sign of a swap and a scaling, on random and nearly
    # singular matrices (a flat cell): equal to round-off of |J|^3
    rng = np.random.default_rng(5)
    J = rng.normal(size=(200, 7, 3, 3))
    J[:100, :, 2] = J[:100, :, 0] + 1e-9 * J[:100, :, 2]  # third row almost the first: det ~ 1e-9
    scale = np.linalg.norm(J, axis=(-2, -1)) ** 3
    assert np.abs(det3(J) - np.linalg.det(J)).max() / scale.max() < 1e-15
    assert np.array_equal(det3(J[..., [1, 0, 2], :]), -det3(J))
    assert np.allclose(det3(2.0 * J), 8.0 * det3(J), rtol=0, atol=1e-14 * scale.max())
    assert det3(np.eye(3)) == 1.0


# --- the reference RBC (Evans-Fung, Table 1) --------------------------------------------------------------------

@pytest.mark.parametrize("order, h, rel", [(1, 0.4, 2e-2), (2, 0.4, 1e-4)])
def test_rbc_octant_volume_and_area(order, h, rel):
    """The mesh encloses the NURBS patch's own volume (eq. 8) and area; P2 to within O(h^4)."""
    geometry = pytest.importorskip("shell_iga.geometry")
    surface, _ = geometry.rbc_octant(3, 24)
    mesh = build_octant_domain(surface, BOX, membrane_size=h, order=order)
    assert part_volumes(mesh)[0] == pytest.approx(geometry.enclosed_volume(surface), rel=rel)
    assert membrane_area(mesh) == pytest.approx(geometry.surface_area(surface), rel=rel)
    assert mesh.stats.min_quality > 0.1 and mesh.stats.min_jacobian_ratio > 0.0


def test_refined_sphere_patch_from_shell_iga_keeps_exact_volume():
    """k-refinement (interior knots, degree 3) leaves the rational sphere exact: the mesh must see the same ball."""
    geometry = pytest.importorskip("shell_iga.geometry")
    mesh = build_octant_domain(geometry.sphere_octant(R, 3, 8), BOX, membrane_size=0.8, order=2)
    assert part_volumes(mesh)[0] == pytest.approx(octant_volume(R, R, R), rel=1e-4)


# --- moving the mesh with the membrane (meshes.moving) ----------------------------------------------------------

@pytest.fixture(scope="module")
def sphere_mover():
    mesh = build_octant_domain(sphere_patch(), BOX, membrane_size=0.4, order=2)
    nodes = membrane_nodes(mesh)
    return mesh, nodes, MeshMover(mesh, nodes)


def test_moving_onto_the_same_membrane_leaves_the_mesh_unchanged(sphere_mover):
    mesh, nodes, mover = sphere_mover
    moved = mover.move(mesh.points[nodes])
    assert np.array_equal(moved.points, mesh.points)
    assert moved.cells is mesh.cells and moved.facets is mesh.facets


@pytest.mark.parametrize("axes", [(3.6, 4.4, 4.8), (2.4, 4.0, 5.6)])
def test_moved_mesh_encloses_the_ellipsoid_the_membrane_moved_to(sphere_mover, axes):
    """Scaling the control net scales the surface, so the membrane nodes' new places are exact ellipsoid points:
    the moved mesh must enclose that ellipsoid, keep every box node on its plane, and stay valid."""
    mesh, nodes, mover = sphere_mover
    moved = mover.move(mesh.points[nodes] * np.array(axes) / R)
    assert part_volumes(moved)[0] == pytest.approx(octant_volume(*axes), rel=1e-4)
    assert part_volumes(moved)[1] == pytest.approx(np.prod(BOX) - octant_volume(*axes), rel=1e-6)
    for tags, axis, at in (((SYM_X,), 0, 0.0), ((SYM_Y,), 1, 0.0), ((SYM_Z,), 2, 0.0),
                           ((OUTER_X,), 0, BOX[0]), ((OUTER_Y,), 1, BOX[1]), ((TOP,), 2, BOX[2])):
        on_plane = np.unique(mesh.facets[np.isin(mesh.facet_tags, tags)])
        assert np.allclose(moved.points[on_plane, axis], at, rtol=0, atol=1e-12)
    assert moved.stats.min_jacobian_ratio > 0.0 and moved.stats.min_quality > 0.0


def test_moving_refuses_a_membrane_stretched_beyond_the_limit(sphere_mover):
    mesh, nodes, mover = sphere_mover
    stretched = mesh.points[nodes] * np.array([1.0, 1.0, 1.5])
    assert mover.move(stretched).stats.min_quality > 0.0
    with pytest.raises(MeshQualityError, match="stretched"):
        mover.move(stretched, max_stretch=1.3)
    flattened = mesh.points[nodes] * np.array([0.2, 1.0, 1.0])
    with pytest.raises(MeshQualityError, match="mean ratio"):
        mover.move(flattened, min_quality=0.2)
    with pytest.raises(MeshQualityError, match="Jacobian"):
        mover.move(flattened, min_jacobian=0.5)
    with pytest.raises(ValueError, match="targets"):
        mover.move(mesh.points[nodes][:-1])


def test_a_gmsh_error_is_a_mesh_quality_error_and_a_programming_error_goes_through(monkeypatch):
    """Issue 22, item 12: only gmsh's own failures (its API raises plain Exception) are retried as bad meshes."""
    import meshes.domain as domain

    def gmsh_fails(dim=3):
        raise Exception("gmsh: could not recover the boundary mesh")

    monkeypatch.setattr(domain.gmsh.model.mesh, "generate", gmsh_fails)
    with pytest.raises(MeshQualityError, match="could not recover"):
        build_octant_domain(sphere_patch(), BOX, membrane_size=0.8, order=1)

    def bug(dim=3):
        raise TypeError("a bug in the caller")

    monkeypatch.setattr(domain.gmsh.model.mesh, "generate", bug)
    with pytest.raises(TypeError, match="a bug"):
        build_octant_domain(sphere_patch(), BOX, membrane_size=0.8, order=1)


def test_the_field_solver_records_the_membrane_size_a_retry_used(monkeypatch):
    from mpi4py import MPI

    import coupling.fields.fem as ffs
    from coupling.scene import load_scene
    from shell_iga.geometry import sphere_octant
    from shell_iga.quadrature import gauss_quadrature

    scene = load_scene(ROOT_SCENES / "sphere_field.toml", ["field_mesh.membrane_size_um=1.0"])
    surface = sphere_octant(3.91, 2, 6)
    solver = ffs.FieldSolver(scene, gauss_quadrature(surface), MPI.COMM_SELF)
    sizes = []

    def first_fails(patch, **args):
        sizes.append(args["membrane_size"])
        if len(sizes) == 1:
            raise MeshQualityError("untangling gave up")
        return "mesh"

    monkeypatch.setattr(solver.membrane, "build", first_fails)  # the mesher behind either shell's membrane
    assert solver._gmsh(surface) == ("mesh", None, None)  # built here: no placement from a child
    assert sizes == [1.0, 0.8] and solver.membrane_sizes == [0.8]
    info = solver.info(SimpleNamespace(stats={"krylov_iterations": 3, "min_quality": 0.2}))
    assert info["membrane_size_um_used"] == 0.8 and info["membrane_sizes_um_used"] == [0.8]  # in results.json


def test_the_iga_field_reports_its_geometry_degrees_and_det_j_under_its_own_name():
    """Issue 22, item 14: the patches take the membrane's degree (here 2) in u, v and are linear across layers,
    whatever field_iga.degree (3) is; their det J ratio is not called a mesh quality."""
    from mpi4py import MPI

    from coupling.fields.iga import IgaFieldSolver
    from coupling.scene import load_scene
    from shell_iga.quadrature import gauss_quadrature

    scene = load_scene(ROOT_SCENES / "sphere_field_iga.toml")
    assert scene["discretization"]["degree"] == 2 and scene["field_iga"]["degree"] == 3
    solver = IgaFieldSolver(scene, gauss_quadrature(sphere_octant_of(scene)), MPI.COMM_SELF)
    info = solver.info(SimpleNamespace(stats={"min_det_J_ratio": 0.3, "krylov_iterations": 0}, timings={"assembly_s": 0, "linear_solve_s": 0}))
    assert info["geometry_order"] == [2, 2, 1] and info["min_det_J_ratio"] == 0.3 and "min_quality" not in info


def sphere_octant_of(scene):
    from coupling.mechanics import membrane_patch

    return membrane_patch(scene)[0]
