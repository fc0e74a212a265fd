"""A PotentialSolver kept across moves of its mesh (field_fem.potential): the solve on the moved points is the
solve of the moved mesh imported afresh, a warm start is exact where eq. (39)'s linearity in the applied potential
says it is, and a solution computed before a move is still evaluated on the points it was computed on."""
from dataclasses import replace

import numpy as np

from field_fem import traction
from field_fem.potential import ElectricalParameters, PotentialSolver, import_mesh, move_mesh, solve_potential
from meshes.domain import build_octant_domain
from meshes.moving import MeshMover, membrane_nodes
from shell_iga.geometry import sphere_octant

RADIUS, BOX = 3.0, (8.0, 8.0, 8.0)
PARAMS = ElectricalParameters(sigma_in=0.5, eps_in=60.0, sigma_out=0.05, eps_out=80.0, membrane_capacitance=10e-3,
                              frequency=5e5, electrode_capacitance=0.144, voltage=1.0)
GROWTH = 1.03  # the moved membrane: the sphere inflated by 3 %


def sphere_points(radius, n=12):
    t = np.linspace(0.1, np.pi / 2 - 0.1, n)
    theta, phi = np.meshgrid(t, t, indexing="ij")
    normals = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1).reshape(-1, 3)
    return radius * normals, normals


def relative(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def sphere_meshes():
    """A gmsh mesh around the sphere and that mesh moved onto the sphere inflated by GROWTH."""
    data = build_octant_domain(sphere_octant(RADIUS, 2, 3), BOX, membrane_size=1.0, growth=0.3, max_size=1.5,
                               order=2)
    nodes = membrane_nodes(data)
    return data, MeshMover(data, nodes).move(GROWTH * data.points[nodes])


def test_moved_warm_solve_is_the_fresh_solve_of_the_moved_mesh():
    data, moved = sphere_meshes()
    solver = PotentialSolver(import_mesh(data), degree=2, solver="gamg", reuse_growth=1.5)
    first = solver.solve(PARAMS, fresh=True)
    points, normals = sphere_points(RADIUS)
    before = traction.membrane_traction(first, points, normals)
    # eq. (39) is linear in the applied potential: the warm start, the last potential scaled by the ratio of the
    # right-hand sides, is already the solution at twice the voltage on the same points
    doubled = solver.solve(replace(PARAMS, voltage=2.0))
    assert doubled.iterations == 0
    assert relative(doubled.phi_out.x.array, 2.0 * first.phi_out.x.array) < 1e-12
    move_mesh(solver.field_mesh, moved.points)
    warm = solver.solve(replace(PARAMS, voltage=1.5), rtol=1e-10)  # warm start, preconditioner of the old points
    assert not warm.fresh_preconditioner
    reference = solve_potential(import_mesh(moved), replace(PARAMS, voltage=1.5), degree=2, solver="mumps")
    grown_points = GROWTH * points
    ours = traction.membrane_traction(warm, grown_points, normals)
    exact = traction.membrane_traction(reference, grown_points, normals)
    for key in ("jump", "traction"):
        assert relative(ours[key], exact[key]) < 1e-7
    # the first solution was computed on the unmoved points: evaluating it now puts them back first
    again = traction.membrane_traction(first, points, normals)
    for key in ("jump", "traction"):
        assert np.array_equal(again[key], before[key])
    solver.destroy()


def test_kept_lu_solves_the_moved_mesh_as_a_fresh_direct_solve():
    # solver "kept-lu": the LU of the unmoved matrix preconditions GMRES on the moved one; the potential is the
    # moved mesh's own direct solve to the Krylov tolerance, in a few iterations; one that takes more than
    # KEPT_LU_ITERATIONS ages the factorisation, and the next solve factorises its own matrix
    from field_fem import potential

    data, moved = sphere_meshes()
    solver = PotentialSolver(import_mesh(data), degree=2, solver="kept-lu", reuse_growth=1.5)
    first = solver.solve(PARAMS, fresh=True)
    assert first.fresh_preconditioner and first.iterations == 1  # GMRES on the matrix's own LU
    move_mesh(solver.field_mesh, moved.points)
    kept = solver.solve(replace(PARAMS, voltage=1.5), rtol=1e-10)
    assert not kept.fresh_preconditioner and 1 <= kept.iterations <= potential.KEPT_LU_ITERATIONS
    reference = solve_potential(import_mesh(moved), replace(PARAMS, voltage=1.5), degree=2, solver="mumps")
    points, normals = sphere_points(GROWTH * RADIUS)
    ours = traction.membrane_traction(kept, points, normals)
    exact = traction.membrane_traction(reference, points, normals)
    for key in ("jump", "traction"):
        assert relative(ours[key], exact[key]) < 1e-8
    limit = potential.KEPT_LU_ITERATIONS
    try:
        potential.KEPT_LU_ITERATIONS = 0  # as if any iteration were too many
        move_mesh(solver.field_mesh, data.points)
        aged = solver.solve(PARAMS, rtol=1e-10)
        assert aged.iterations >= 1
    finally:
        potential.KEPT_LU_ITERATIONS = limit
    assert not aged.fresh_preconditioner
    move_mesh(solver.field_mesh, moved.points)
    again = solver.solve(replace(PARAMS, voltage=1.5), rtol=1e-10)
    assert again.fresh_preconditioner and again.iterations <= 1
    solver.destroy()


def test_free_pattern_matrix_changes_no_bit_of_the_solves(monkeypatch):
    # GMRES and the finest smoother multiply by the matrix without the pinned and Dirichlet dofs' stored zeros; a
    # product with it adds the same nonzero terms in the same order as the full matrix's, so the fresh, the warm
    # reused and the moved solves are those on the full matrix to the last bit
    from field_fem import _dolfinx

    data, moved = sphere_meshes()
    runs = {}
    for free in (False, True):
        monkeypatch.setattr(_dolfinx, "FREE_PATTERN", free)
        solver = PotentialSolver(import_mesh(data), degree=2, solver="gamg", reuse_growth=1.5)
        solutions = [solver.solve(PARAMS, fresh=True)]
        move_mesh(solver.field_mesh, moved.points)
        solutions.append(solver.solve(replace(PARAMS, voltage=1.5)))
        move_mesh(solver.field_mesh, 0.5 * (data.points + moved.points))
        solutions.append(solver.solve(replace(PARAMS, voltage=2.0)))
        assert [s.fresh_preconditioner for s in solutions] == [True, False, False]
        assert (solver.system[2].free is not None) == free
        runs[free] = [(s.iterations, s.phi_in.x.array.copy(), s.phi_out.x.array.copy()) for s in solutions]
        solver.destroy()
    for (its_full, in_full, out_full), (its_free, in_free, out_free) in zip(runs[False], runs[True]):
        assert its_full == its_free > 0
        assert np.array_equal(in_full, in_free) and np.array_equal(out_full, out_free)


def test_kept_dirichlet_conditions_follow_the_moved_points():
    # the conditions' dofs are located once per mesh; their values, a function of the points, are interpolated on
    # the moved ones: a fresh solve on the moved mesh is the solve of the moved mesh imported afresh, bit for bit
    from field_fem.potential import TAGS

    def values(x):
        return 0.5 + 0.1 * x[:, 0] - 0.05 * x[:, 1]

    dirichlet = {TAGS["sym_z"]: values}
    data, moved = sphere_meshes()
    solver = PotentialSolver(import_mesh(data), degree=2, solver="gamg", reuse_growth=1.5)
    before = solver.solve(PARAMS, dirichlet, fresh=True)
    move_mesh(solver.field_mesh, moved.points)
    kept = solver.solve(PARAMS, dirichlet, fresh=True)
    afresh = PotentialSolver(import_mesh(moved), degree=2, solver="gamg", reuse_growth=1.5)
    reference = afresh.solve(PARAMS, dirichlet, fresh=True)
    assert np.array_equal(kept.phi_out.x.array, reference.phi_out.x.array)
    assert np.array_equal(kept.phi_in.x.array, reference.phi_in.x.array)
    assert not np.allclose(kept.phi_out.x.array, before.phi_out.x.array, rtol=1e-6)
    # and the potential on z = 0 (the fluid's dofs there) is the condition at the moved nodes
    points = kept.phi_out.function_space.tabulate_dof_coordinates()
    on_plane = np.flatnonzero((np.abs(points[:, 2]) < 1e-12) & solver.actives[1])
    assert len(on_plane) > 10  # and they moved: the condition's values there changed with them
    assert not np.allclose(before.phi_out.x.array[on_plane], kept.phi_out.x.array[on_plane], rtol=1e-6, atol=0)
    assert np.allclose(kept.phi_out.x.array[on_plane], values(points[on_plane]), rtol=1e-9, atol=0)
    solver.destroy()
    afresh.destroy()


def test_a_warm_fresh_solve_is_the_cold_one_within_the_tolerance_and_carries_to_another_solver():
    # a voltage step's first solve on the moved mesh (coupling.fields.fem.WARM_STEP_START): its own GAMG, started
    # from the last potential scaled; the same potential as the zero start's to the Krylov tolerance, in fewer
    # iterations. start()/set_start() hand that start to another solver of the same mesh (a resumed run's): the
    # same bits and iterations
    data, moved = sphere_meshes()
    params = replace(PARAMS, voltage=1.5)
    solvers = [PotentialSolver(import_mesh(data), degree=2, solver="gamg", reuse_growth=1.5) for _ in range(3)]
    cold_solver, warm_solver, resumed = solvers
    for solver in (cold_solver, warm_solver):
        solver.solve(PARAMS, fresh=True)
        move_mesh(solver.field_mesh, moved.points)
    resumed.set_start(*warm_solver.start())  # before its system exists: kept until it is made
    move_mesh(resumed.field_mesh, moved.points)
    cold = cold_solver.solve(params, fresh=True)
    warm, again = (s.solve(params, fresh=True, warm=True) for s in (warm_solver, resumed))
    assert cold.fresh_preconditioner and warm.fresh_preconditioner
    assert warm.iterations < cold.iterations
    for a, b in ((warm.phi_in, cold.phi_in), (warm.phi_out, cold.phi_out)):
        assert relative(a.x.array, b.x.array) < 1e-8
    assert again.iterations == warm.iterations
    assert np.array_equal(again.phi_in.x.array, warm.phi_in.x.array)
    assert np.array_equal(again.phi_out.x.array, warm.phi_out.x.array)
    for solver in solvers:
        solver.destroy()
