"""The untangling of a curved mesh (meshes.domain._untangle: gmsh's elastic analogy and local optimiser, started from
the own curving of the membrane's nodes) on the default run's 1.5 V net, whose curved mesh has inverted cells: after
it every cell is positive on the whole of it (certified by the Bernstein coefficients of det J, not only sampled),
the membrane's nodes lie on the exact NURBS surface, the box planes' nodes on their planes, and the cells, facets
and tags are those of the first-order mesh."""
import itertools
from math import factorial
from pathlib import Path

import numpy as np
import pytest

import meshes.domain as domain
from coupling.api import load_scene
from coupling.model import membrane_patch
from meshes.domain import MEMBRANE, build_octant_domain
from meshes.quality import det3, jacobian_ratio
from meshes.simplex import TETRAHEDRON_EDGES, jacobians
from shell_iga.nurbs import closest_parameters
from test_second_order import closest_points

NET = Path(__file__).parent / "data" / "net_1p5V_nm.txt"
ALPHA = np.array([a for a in itertools.product(range(4), repeat=4) if sum(a) == 3])  # cubic Bernstein indices
# the Bernstein basis at the P3 lattice points alpha / 3; its inverse maps values there to coefficients
TO_BERNSTEIN = np.linalg.inv([[factorial(3) / np.prod([factorial(int(k)) for k in a]) * np.prod((b / 3.0) ** a)
                               for a in ALPHA] for b in ALPHA])


def bernstein_ratio(points, cells):
    """min_k b_k / d_c of each P2 tetrahedron: det J of its map is a cubic, fixed by its values on the P3 lattice,
    b_k its 20 Bernstein-Bezier coefficients and d_c the straight cell's det J. The basis is non-negative on the
    cell and sums to 1, so det J >= min_k b_k in the whole cell: a ratio > 0 certifies the cell positive."""
    det = det3(jacobians(points, cells, ALPHA[:, 1:] / 3.0))
    x = points[cells[:, :4]]
    straight = np.einsum("ci,ci->c", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]))
    return (det @ TO_BERNSTEIN.T).min(axis=1) / straight


def random_p2_cells(rng, n, bend):
    """n positively oriented P2 tetrahedra: random corners, the mid-edge nodes pushed off their chords by bend."""
    corners = rng.normal(size=(n, 4, 3))
    e = corners[:, 1:] - corners[:, :1]
    corners[..., 0] *= np.sign(np.einsum("ci,ci->c", e[:, 0], np.cross(e[:, 1], e[:, 2])))[:, None]  # mirrored: det > 0
    mids = 0.5 * (corners[:, [a for a, _ in TETRAHEDRON_EDGES]] + corners[:, [b for _, b in TETRAHEDRON_EDGES]])
    mids += bend * rng.normal(size=mids.shape)
    points = np.concatenate([corners, mids], axis=1).reshape(-1, 3)
    return points, np.arange(10 * n).reshape(n, 10)


def test_the_bernstein_ratio_bounds_det_j_from_below_and_is_1_on_straight_cells():
    rng = np.random.default_rng(3)
    points, cells = random_p2_cells(rng, 400, 0.15)
    x = points[cells[:, :4]]
    straight = np.einsum("ci,ci->c", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]))
    # a dense sample of the cell (the P12 lattice) never goes below the bound: det J >= min_k b_k
    n = 12
    lattice = np.array([(i, j, k) for i in range(n + 1) for j in range(n + 1 - i) for k in range(n + 1 - i - j)]) / n
    J = jacobians(points, cells, lattice)
    dense = np.linalg.det(J).min(axis=1) / straight
    ratio = bernstein_ratio(points, cells)
    assert np.all(dense >= ratio - 1e-12)
    # a vertex's coefficient is det J at that vertex, so the bound is at most the smallest vertex value
    vertex = np.linalg.det(jacobians(points, cells, np.vstack([np.zeros(3), np.eye(3)]))).min(axis=1) / straight
    assert np.all(ratio <= vertex + 1e-12)
    assert np.any(ratio < 0) and np.any(ratio > 0)  # the sample holds both kinds
    # straight cells: det J is constant, every coefficient equals it
    flat, cells = random_p2_cells(rng, 50, 0.0)
    assert np.allclose(bernstein_ratio(flat, cells), 1.0, atol=1e-12)


@pytest.fixture(scope="module")
def untangled():
    """The 1.5 V net's mesh as the run builds it, and the curved mesh before its untangling (the first-order mesh
    with gmsh's straight second order and the membrane's nodes curved)."""
    patch, _ = membrane_patch(load_scene("scenes/electrodeformation.toml"))
    net = patch.with_control_points(np.loadtxt(NET).reshape(patch.control_points.shape) / 1000.0)
    before = []
    untangle = domain._untangle

    def spy(volume_tags, face_tags):
        before.append(domain._extract(volume_tags, face_tags))
        return untangle(volume_tags, face_tags)

    mp = pytest.MonkeyPatch()
    mp.setattr(domain, "_untangle", spy)
    try:
        mesh = build_octant_domain(net, (25.0, 25.0, 10.0), membrane_size=0.5, growth=0.3, max_size=4.0, order=2,
                                   project=closest_points(net))
    finally:
        mp.undo()
    return net, mesh, before


def test_the_untangled_mesh_is_positive_everywhere_on_the_first_order_topology(untangled):
    net, mesh, before = untangled
    assert len(before) == 1  # the own curving inverted cells, and the untangling ran
    curved_points, curved_cells, curved_tags, curved_facets, curved_facet_tags = before[0]
    assert bernstein_ratio(curved_points, curved_cells).min() < 0.0  # the case needs untangling (-0.28 measured)
    # every cell certified positive on the whole of it (0.104 measured, as after gmsh's setOrder and default passes)
    assert bernstein_ratio(mesh.points, mesh.cells).min() > 0.0
    assert mesh.stats.min_jacobian_ratio == pytest.approx(jacobian_ratio(mesh.points, mesh.cells).min())
    # the same cells, facets and tags as the curved first-order mesh: only nodes moved
    for got, want in ((mesh.cells, curved_cells), (mesh.cell_tags, curved_tags), (mesh.facets, curved_facets),
                      (mesh.facet_tags, curved_facet_tags)):
        assert np.array_equal(got, want)


def test_the_untangling_keeps_the_membrane_on_the_exact_surface_and_the_planes_on_the_planes(untangled):
    net, mesh, before = untangled
    curved_points = before[0][0]
    on_membrane = np.unique(mesh.facets[mesh.facet_tags == MEMBRANE])
    x = mesh.points[on_membrane]
    uv = closest_parameters(net, x)
    assert np.abs(net.evaluate(uv[:, 0], uv[:, 1]) - x).max() < 1e-9  # a node moved along the NURBS stays on it
    moved = np.linalg.norm(mesh.points - curved_points, axis=1) > 0.0
    assert moved[on_membrane].any()  # gmsh slides some of them: the check above is not vacuous
    # nodes on a box plane keep their coordinate normal to it
    for tag, axis, value in ((domain.SYM_X, 0, 0.0), (domain.SYM_Y, 1, 0.0), (domain.SYM_Z, 2, 0.0),
                             (domain.OUTER_X, 0, 25.0), (domain.OUTER_Y, 1, 25.0), (domain.TOP, 2, 10.0)):
        nodes = np.unique(mesh.facets[mesh.facet_tags == tag])
        assert np.abs(mesh.points[nodes, axis] - value).max() < 1e-12
    # a small move: at most a tenth of the membrane's mesh size 0.5 um (0.026 um measured)
    assert np.linalg.norm(mesh.points - curved_points, axis=1).max() < 0.1 * 0.5
