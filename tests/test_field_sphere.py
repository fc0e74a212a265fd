"""The membrane-jump potential and its Maxwell traction on the exact single-shell sphere (Table 3, 500 kHz):
measured convergence rates for P1 and P2, traction accuracy, resultants, solver agreement, mesh import, a 1D
electrode solution reproduced exactly, output and bad input."""

import functools
import time

import basix
import numpy as np
import pytest

from field_fem import _dolfinx, output, potential, side_evaluation, traction, units
from field_fem.potential import TAGS, ElectricalParameters, import_mesh, solve_potential
from field_fem.sphere import table3_sphere
from meshes.domain import build_octant_domain
from shell_iga.geometry import sphere_octant
from meshes.simplex import tetrahedron_volumes, triangle_areas

SPHERE = table3_sphere()
RNG = np.random.default_rng(3)
BOX = (8.0, 8.0, 8.0)
TABLE3 = ElectricalParameters(sigma_in=0.5, eps_in=60.0, sigma_out=0.05, eps_out=80.0, membrane_capacitance=10e-3,
                              frequency=5e5)
CI_SIZES = (1.0, 0.8, 0.6)


def sphere_patch(radius):
    """Exact rational (2, 2) sphere octant in the shared parametrisation (u meridian from +x, v azimuth)."""
    return sphere_octant(radius, 2, 3)


def octant_quadrature(radius, n=24):
    """Gauss points, outward normals and weights (dGamma) on the exact sphere octant."""
    t, w = np.polynomial.legendre.leggauss(n)
    angle, weight = np.pi / 4 * (t + 1), np.pi / 4 * w
    theta, phi = np.meshgrid(angle, angle, indexing="ij")
    normals = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1).reshape(-1, 3)
    return radius * normals, normals, (np.outer(weight, weight) * np.sin(theta)).ravel() * radius ** 2


POINTS, NORMALS, WEIGHTS = octant_quadrature(SPHERE.radius)


def surface_l2(values, weights=WEIGHTS):
    values = np.abs(values) if values.ndim == 1 else np.linalg.norm(values, axis=1)
    return np.sqrt(np.sum(weights * values ** 2))


@functools.lru_cache(maxsize=None)
def mesh_data(order, h):
    return build_octant_domain(sphere_patch(SPHERE.radius), BOX, membrane_size=h, growth=0.3, max_size=h,
                               order=order)


@functools.lru_cache(maxsize=None)
def sphere_solution(order, h, solver=potential.DEFAULT_SOLVER):
    data = mesh_data(order, h)
    field_mesh = import_mesh(data)
    start = time.perf_counter()
    solution = solve_potential(field_mesh, TABLE3, degree=order, solver=solver, dirichlet=SPHERE.box_dirichlet())
    seconds = time.perf_counter() - start
    loads = traction.membrane_traction(solution, POINTS, NORMALS)
    exact_traction = SPHERE.traction(POINTS)
    return {
        "solution": solution, "loads": loads, "seconds": seconds,
        "h": (np.prod(BOX) / len(data.cells)) ** (1 / 3),  # the mean cell size of these uniform meshes
        "e_in": _dolfinx.region_l2_error(solution.phi_in, field_mesh.cell_tags, TAGS["cell"], SPHERE.phi_in),
        "e_out": _dolfinx.region_l2_error(solution.phi_out, field_mesh.cell_tags, TAGS["fluid"], SPHERE.phi_out),
        "e_jump_fem": _dolfinx.membrane_l2_error(solution.phi_in, solution.phi_out, field_mesh.facet_tags,
                                                 TAGS["membrane"], SPHERE.jump),
        "e_jump": surface_l2(loads["jump"] - SPHERE.jump(POINTS)) / surface_l2(SPHERE.jump(POINTS)),
        "e_traction": surface_l2(loads["traction"] - exact_traction) / surface_l2(exact_traction),
    }


def rate(results, key):
    h = [r["h"] for r in results]
    return np.polyfit(np.log(h), np.log([r[key] for r in results]), 1)[0]


# Expected L2 rates: Phi and [[Phi]] h^(p+1) (P2 on second-order geometry, whose membrane error is h^3); the
# traction needs grad Phi, h^p. The interior exact field is linear, inside the P2 space, so there only the
# interface error enters and the measured rate (about 3.9) exceeds 3: we check that one from below.
EXPECTED = {1: {"e_in": 2, "e_out": 2, "e_jump_fem": 2, "e_jump": 2, "e_traction": 1},
            2: {"e_out": 3, "e_jump_fem": 3, "e_jump": 3, "e_traction": 2}}


@pytest.mark.parametrize("order", [1, 2])
def test_convergence_rates_on_the_exact_sphere(order):
    results = [sphere_solution(order, h) for h in CI_SIZES]
    for key, expected in EXPECTED[order].items():
        assert abs(rate(results, key) - expected) < 0.3, (key, rate(results, key))
    if order == 2:
        assert rate(results, "e_in") > 3 - 0.3


def test_p2_traction_within_one_percent_and_half_cell_resultant():
    result = sphere_solution(2, CI_SIZES[-1])
    assert result["e_traction"] < 0.01
    f, f_exact = result["loads"]["traction"], SPHERE.traction(POINTS)
    # half cell z >= 0: four octants mirrored in x and y; their x and y forces cancel, z adds up
    half = 4 * np.sum(WEIGHTS * f[:, 2])
    assert half == pytest.approx(4 * np.sum(WEIGHTS * f_exact[:, 2]), rel=2e-3)
    assert half > 0  # the field stretches the cell along z
    # The whole sphere's net force vanishes by the model's mirror symmetry alone, so that says nothing; the octant's
    # full force vector (its x and y parts cancel only against the mirrored octants) is what the field must get right.
    octant, octant_exact = WEIGHTS @ f, WEIGHTS @ f_exact
    assert np.abs(octant - octant_exact).max() < 2e-3 * np.linalg.norm(octant_exact)
    assert np.abs(octant_exact[:2]).min() > 0.05 * np.linalg.norm(octant_exact)  # a non-trivial comparison


def test_jump_traction_and_fields_are_finite_and_consistent():
    loads = sphere_solution(1, CI_SIZES[0])["loads"]
    np.testing.assert_allclose(loads["jump"], loads["phi_out"] - loads["phi_in"], rtol=0, atol=0)
    for key in ("e_in", "e_out", "traction"):
        assert loads[key].shape == (len(POINTS), 3) and np.all(np.isfinite(loads[key]))


@pytest.mark.parametrize("order", [1, 2])
def test_side_evaluation_reproduces_linear_fields_even_outside_the_cells(order):
    """Isoparametric P1/P2 contain the linear functions, so each side's value and gradient at the NURBS points are
    exact, also where the point lies outside the chosen cell (the FEM membrane is only an approximation)."""
    solution = sphere_solution(order, CI_SIZES[0])["solution"]
    field_mesh = solution.field_mesh
    slope, offset = np.array([0.3, -1.2, 0.7 + 0.5j]), 0.25 - 0.1j
    for u, region in ((solution.phi_in.copy(), "cell"), (solution.phi_out.copy(), "fluid")):
        u.interpolate(lambda x: offset + slope @ x)
        cells = _dolfinx.owned_cells_near(field_mesh.cell_tags, field_mesh.facet_tags, TAGS[region],
                                          TAGS["membrane"])
        phi, grad = side_evaluation.side_values(u, cells, POINTS, field_mesh.mesh.comm)
        np.testing.assert_allclose(phi, offset + POINTS @ slope, rtol=0, atol=1e-12)
        np.testing.assert_allclose(grad, np.broadcast_to(slope, grad.shape), rtol=0, atol=1e-11)


def test_pull_back_inverts_the_curved_cell_map():
    solution = sphere_solution(2, CI_SIZES[0])["solution"]
    field_mesh = solution.field_mesh
    cells = _dolfinx.owned_cells_near(field_mesh.cell_tags, field_mesh.facet_tags, TAGS["cell"], TAGS["membrane"])
    nodes, _ = _dolfinx.cell_polynomials(solution.phi_in, cells)
    X = RNG.uniform(-0.2, 0.6, size=(len(nodes), 3))  # inside and up to 0.2 outside the reference cell
    N, _ = _dolfinx.lagrange_tabulate(2, X)
    points = np.einsum("qa,qai->qi", N, nodes)
    edges = np.array(basix.topology(basix.CellType.tetrahedron)[1])  # node 4 + i sits on edge i
    bulge = np.linalg.norm(nodes[:, 4:] - nodes[:, edges].mean(axis=2), axis=-1)
    assert bulge.max() > 1e-2  # the membrane cells are curved
    np.testing.assert_allclose(side_evaluation.pull_back(nodes, points, 2), X, rtol=0, atol=1e-10)


def test_gamg_and_mumps_give_the_same_membrane_loads():
    gamg = sphere_solution(2, CI_SIZES[0], "gamg")["loads"]
    mumps = sphere_solution(2, CI_SIZES[0], "mumps")["loads"]
    assert surface_l2(gamg["traction"] - mumps["traction"]) < 1e-7 * surface_l2(mumps["traction"])
    assert surface_l2(gamg["jump"] - mumps["jump"]) < 1e-8 * surface_l2(mumps["jump"])


@pytest.mark.parametrize("order", [1, 2])
def test_imported_tags_measure_what_the_mesh_data_says(order):
    data = mesh_data(order, CI_SIZES[0])
    field_mesh = import_mesh(data)
    volumes = tetrahedron_volumes(data.points, data.cells)
    for region in ("cell", "fluid"):
        expected = volumes[data.cell_tags == TAGS[region]].sum()
        assert _dolfinx.tagged_measure(field_mesh, 3, TAGS[region]) == pytest.approx(expected, rel=1e-10)
    areas = triangle_areas(data.points, data.facets)
    for tag in np.unique(data.facet_tags):
        assert _dolfinx.tagged_measure(field_mesh, 2, tag) == pytest.approx(areas[data.facet_tags == tag].sum(),
                                                                             rel=1e-6)


def test_homogeneous_medium_with_electrode_gives_the_exact_linear_potential():
    """sigma_1 = sigma_2, a transparent membrane: Phi = V/2 + g z, g from Robin (38): sigma* g = Y_e (V - Phi(Lz))."""
    params = ElectricalParameters(0.2, 80.0, 0.2, 80.0, membrane_capacitance=10e-3, membrane_conductance=1e13,
                                  electrode_capacitance=0.144, frequency=5e5, voltage=2.0)
    field_mesh = import_mesh(mesh_data(1, CI_SIZES[0]))
    solution = solve_potential(field_mesh, params, degree=1, solver="mumps")
    sigma, ye, lz, v = solution.sigma_in, units.admittance(0, 0.144, 5e5), BOX[2], 2.0
    g = ye * (v / 2) / (sigma + ye * lz)
    exact = lambda x: v / 2 + g * x[:, 2]  # noqa: E731
    scale = _dolfinx.region_l2_error(solution.phi_out, field_mesh.cell_tags, TAGS["fluid"], lambda x: 0 * x[:, 0])
    for u, region in ((solution.phi_in, "cell"), (solution.phi_out, "fluid")):
        assert _dolfinx.region_l2_error(u, field_mesh.cell_tags, TAGS[region], exact) < 1e-7 * scale


def test_write_potential_vtu_holds_each_side_on_its_region(tmp_path):
    import meshio

    from coupling.writer import VTK_TETRA, write_vtu  # the coupled run's writer (FieldSolver.write_potential)

    points, tetrahedra, data, tags = output.potential_cells(sphere_solution(2, CI_SIZES[0])["solution"])
    write_vtu(tmp_path / "phi.vtu", points, tetrahedra, VTK_TETRA, data, {"region": tags})
    mesh = meshio.read(tmp_path / "phi.vtu")
    region = np.repeat(mesh.cell_data["region"][0], 4)
    for name, tag, exact in (("phi_in", TAGS["cell"], SPHERE.phi_in), ("phi_out", TAGS["fluid"], SPHERE.phi_out)):
        x = mesh.points[region == tag]
        value = mesh.point_data[f"{name}_re_V"][region == tag] + 1j * mesh.point_data[f"{name}_im_V"][region == tag]
        assert np.abs(value - exact(x)).max() < 1e-2 * np.abs(exact(x)).max()
    assert set(np.unique(region)) == {TAGS["cell"], TAGS["fluid"]}


def test_bad_input_raises_value_error_naming_it():
    solution = sphere_solution(1, CI_SIZES[0])["solution"]
    field_mesh = solution.field_mesh
    with pytest.raises(ValueError, match="degree"):
        solve_potential(field_mesh, TABLE3, degree=3)
    with pytest.raises(ValueError, match="solver"):
        solve_potential(field_mesh, TABLE3, solver="cg")
    with pytest.raises(ValueError, match="dirichlet"):
        solve_potential(field_mesh, TABLE3, dirichlet={TAGS["membrane"]: SPHERE.phi_out})
    with pytest.raises(ValueError, match="points"):
        traction.membrane_traction(solution, POINTS[:, :2], NORMALS[:, :2])
    data = mesh_data(1, CI_SIZES[0])
    no_membrane = type("MeshData", (), dict(points=data.points, cells=data.cells, cell_tags=data.cell_tags,
                                            facets=data.facets, facet_tags=np.full_like(data.facet_tags, 20)))
    with pytest.raises(ValueError, match="facet_tags"):
        import_mesh(no_membrane)


@pytest.mark.slow
@pytest.mark.parametrize("order, sizes", [(1, (1.0, 0.8, 0.6, 0.5, 0.4, 0.3)), (2, (1.0, 0.8, 0.6, 0.5, 0.4))])
def test_refinement_study(order, sizes):
    results = [sphere_solution(order, h) for h in sizes]
    for h, r in zip(sizes, results):
        print(f"P{order} h={h} n_dofs={r['solution'].n_dofs} its={r['solution'].iterations} "
              f"solve={r['seconds']:.1f}s " + " ".join(f"{k}={r[k]:.3e}" for k in EXPECTED[1]))
    print({key: round(rate(results, key), 2) for key in EXPECTED[1]})
    for key, expected in EXPECTED[order].items():
        assert abs(rate(results, key) - expected) < 0.3
    assert results[-1]["e_traction"] < 0.01 or order == 1
