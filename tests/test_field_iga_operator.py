"""field_iga.operator: the per-element, sum-factorised assembly with its per-run cache, and the MUMPS solve.

Truths: sum factorisation is the per-point triple sum reordered; with the former cells it gives the former matrix;
constants are in the stiffness's kernel (partition of unity) and make no membrane jump; the interior patch's
volume is the exact sphere octant's; a cached operator on a moved membrane gives a fresh operator's matrix, a kept
membrane trace a fresh trace's tractions (and the trace is the trivariate spline on the face), the frame's kept fit
basis the moved membrane's tangents; MUMPS's LDL^T and SuperLU solve the complex symmetric system alike.
"""
import numpy as np
import pytest

from field_fem.sphere import table3_sphere
from field_iga import operator as op_module
from field_iga.operator import SPLIT_ALL, FieldOperator, QuadratureRule, operator_for, sum_factorised
from field_iga.patches import DegenerateParametrisation, fluid_frame, octant_patches
from field_iga.potential import (REUSE_ITERATIONS, Media, _assemble, _check_dirichlet, solve_potential,
                                 solve_potential_reference)
from field_iga.space import Resolution, discretise
from shell_iga.geometry import rbc_octant, sphere_octant

SPHERE_BOX = (12.0, 12.0, 12.0)
RBC_BOX = (25.0, 25.0, 10.0)
R = 3.91


def _sphere(ctrl=6, resolution=Resolution(3, 3, 2, 2, 2, 1.0, elements_offset=1)):
    membrane = sphere_octant(R, 2, ctrl)
    frame = fluid_frame(membrane, SPHERE_BOX)
    return membrane, frame, discretise(octant_patches(membrane, frame), resolution)


def _media(voltage=0.0):
    exact = table3_sphere()
    return exact, Media(exact.sigma_in, exact.sigma_out, exact.membrane_admittance, exact.eps_in, exact.eps_out,
                        0.3 + 0.2j, voltage)


def _stiffness_matrix(op, d):
    data = op.stiffness("interior", d.interior.patch) + op.stiffness("fluid", d.fluid.patch)
    return op.pattern.matrix(data)


def test_sum_factorisation_is_the_per_point_triple_sum():
    rng = np.random.default_rng(1)
    c, g, p1 = 3, 4, 3
    A = rng.random((c, 3, 3, g, g, g))
    G = A + A.transpose(0, 2, 1, 3, 4, 5)
    B = [rng.random((c, 2, p1, g)) for _ in range(3)]
    # grad_xi N_a at each point, built as the outer products the factorisation avoids
    V = [b[:, 0] for b in B]
    D = [b[:, 1] for b in B]
    dN = np.stack([np.einsum("caq,cbr,cds->cabdqrs", D[0], V[1], V[2]),
                   np.einsum("caq,cbr,cds->cabdqrs", V[0], D[1], V[2]),
                   np.einsum("caq,cbr,cds->cabdqrs", V[0], V[1], D[2])], axis=1).reshape(c, 3, p1 ** 3, g ** 3)
    K = np.einsum("cian,cijn,cjbn->cab", dN, G.reshape(c, 3, 3, -1), dN)
    assert np.abs(sum_factorised(G, *B) - K).max() < 1e-12 * np.abs(K).max()


def test_split_rule_reproduces_the_former_assembly_to_round_off():
    # the former cells (split at the shell's knots) and points (p + 1) through the new code: the former matrix
    _, frame, d = _sphere()
    exact, media = _media()
    dirichlet = {k: exact.phi_out for k in ("top", "outer_x", "outer_y")}
    new = solve_potential(d, media, dirichlet, rule=QuadratureRule(points=4, split_below=SPLIT_ALL), solver="splu")
    old = solve_potential_reference(d, media, dirichlet)
    assert np.linalg.norm(new.coefficients - old.coefficients) < 1e-12 * np.linalg.norm(old.coefficients)


@pytest.mark.parametrize("membrane, box", [(sphere_octant(R, 2, 6), SPHERE_BOX), (rbc_octant(3, 12)[0], RBC_BOX)],
                         ids=["sphere", "rbc"])
def test_constants_are_in_the_kernel_and_make_no_jump(membrane, box):
    d = discretise(octant_patches(membrane, fluid_frame(membrane, box)), Resolution(3, 3, 2, 2, 2))
    op = FieldOperator(d)
    ones = np.ones(d.n_dof)
    K = _stiffness_matrix(op, d)
    assert np.abs(K @ ones).max() < 1e-11 * np.abs(K.data).max()
    M = op.pattern.matrix(op.membrane_term(d))
    assert np.abs(M @ ones).max() < 1e-12 * np.abs(M.data).max()
    # ... while the membrane term of a jump of one is the membrane's area: 1/8 of the sphere's 4 pi R^2
    if membrane.degree == (2, 2):
        jump = np.where(np.arange(d.n_dof) > d.interior.dofs.max(), 1.0, 0.0)
        assert jump @ (M @ jump) == pytest.approx(0.5 * np.pi * R ** 2, rel=1e-6)


# Where the shell's knots (p = 2: C1, at 1/4, 1/2, 3/4) nest in the field's, the element rule is exact to round-off;
# with 3 field elements they do not, and measured: the fluid's volume 2.1e-5 short at p + 2 points (the split rule
# 1e-11), while the sphere scene's traction errors moved by 0.0005-0.001 % (docs/field_iga_cost.md).
@pytest.mark.parametrize("rule, elements", [(QuadratureRule(), 4), (QuadratureRule(split_below=SPLIT_ALL), 3)],
                         ids=["element_nested", "split"])
def test_patch_volumes_are_the_sphere_octant_and_the_box_less_it(rule, elements):
    _, _, d = _sphere(resolution=Resolution(3, elements, 2, 2, 2, 1.0, elements_offset=1))
    op = FieldOperator(d, rule)
    octant = np.pi * R ** 3 / 6
    assert op.volumes["interior"].volume(d.interior.patch) == pytest.approx(octant, rel=1e-10)
    assert op.volumes["fluid"].volume(d.fluid.patch) == pytest.approx(np.prod(SPHERE_BOX) - octant, rel=1e-10)


def test_cached_operator_on_a_moved_membrane_equals_a_fresh_one():
    membrane, frame, d = _sphere()
    op_module._CACHE.clear()
    exact, media = _media(voltage=1.0)
    first = solve_potential(d, media)  # builds and keeps the operator of this structure, and its factorisation
    rng = np.random.default_rng(3)
    moved = membrane.with_control_points(membrane.control_points * (1.0 + 0.03 * rng.random(membrane.shape)[..., None]))
    d_moved = discretise(octant_patches(moved, frame), d.resolution)
    assert operator_for(d_moved) is operator_for(d)  # one structure, one operator
    dirichlet = _check_dirichlet(None, media)
    A_cached, b_cached, fixed_cached = _assemble(d_moved, media, dirichlet, operator_for(d_moved), {})
    A_fresh, b_fresh, fixed_fresh = _assemble(d_moved, media, dirichlet, FieldOperator(d_moved), {})
    assert (A_cached != A_fresh).nnz == 0 and np.array_equal(b_cached, b_fresh) and fixed_cached == fixed_fresh
    # the solve on the moved membrane starts from the kept factorisation: GMRES on it, to RTOL
    cached = solve_potential(d_moved, media)
    fresh = solve_potential(d_moved, media, operator=FieldOperator(d_moved))
    assert 1 < cached.stats["krylov_iterations"] <= REUSE_ITERATIONS and fresh.stats["krylov_iterations"] == 0
    assert np.linalg.norm(cached.coefficients - fresh.coefficients) < 1e-6 * np.linalg.norm(fresh.coefficients)
    assert np.linalg.norm(cached.coefficients - first.coefficients) > 1e-3 * np.linalg.norm(first.coefficients)


def test_mumps_and_superlu_solve_the_complex_symmetric_system_alike():
    _, _, d = _sphere()
    _, media = _media(voltage=2.0)
    a = solve_potential(d, media, solver="mumps")
    b = solve_potential(d, media, solver="splu")
    assert a.stats["residual"] < 1e-12 and b.stats["residual"] < 1e-12
    assert np.linalg.norm(a.coefficients - b.coefficients) < 1e-11 * np.linalg.norm(b.coefficients)
    with pytest.raises(ValueError, match="solver"):
        solve_potential(d, media, solver="cg")


def test_degenerate_map_is_refused_by_the_element_assembly():
    membrane, frame, _ = _sphere(ctrl=3)
    swollen = membrane.with_control_points(membrane.control_points * 3.2)
    d = discretise(octant_patches(swollen, frame), Resolution(2, 2, 2, 2, 2))
    with pytest.raises(DegenerateParametrisation, match="fluid patch: det J"):
        solve_potential(d, _media()[1])


def test_element_rule_is_the_split_rule_where_the_shell_knots_nest_in_the_field_knots():
    # shell knots 1/4, 1/2, 3/4 (C1) and 4 field elements per direction: no element straddles a knot of the map
    _, _, d = _sphere(resolution=Resolution(3, 4, 2, 2, 2, 1.0, elements_offset=1))
    element, split = (_stiffness_matrix(FieldOperator(d, r), d) for r in (QuadratureRule(split_below=0),
                                                                          QuadratureRule(split_below=SPLIT_ALL)))
    assert abs(element - split).max() < 1e-13 * abs(split).max()


def test_intermediate_surface_is_the_sphere_at_rest_and_follows_a_stretched_tip(monkeypatch):
    import field_iga.patches as patches
    from field_iga.patches import intermediate_radius

    membrane, _ = rbc_octant(3, 12)
    frame = fluid_frame(membrane, RBC_BOX)
    su, sv = frame.samples
    x, xu, xv = membrane.derivatives(su, sv)[:3]
    n = np.cross(xu, xv)
    rest = x + frame.offset * n / np.linalg.norm(n, axis=1)[:, None]
    assert np.all(intermediate_radius(frame, rest) == frame.intermediate_radius)  # the resting cell's M unchanged
    # along a ray, the radius is continuous and non-decreasing in the offset's distance, half a gap beyond it
    r = np.linspace(0.5, 9.0, 2001) * frame.intermediate_radius / 9.0 * 1.3
    radius = intermediate_radius(frame, np.stack([np.zeros_like(r), np.zeros_like(r), r], axis=1))
    assert np.all(np.diff(radius) >= 0) and np.abs(np.diff(radius)).max() < 2 * (r[1] - r[0])
    assert np.all(radius >= np.minimum(r + 0.5 * frame.gap, 0.5 * (r + RBC_BOX[2])) - 1e-12)
    # the cell stretched along z until its offset passes the sphere (tip 7.0 um, R_mid 6.96 um): carried, while
    # the sphere as M folds the fluid patch there
    stretched = membrane.with_control_points(membrane.control_points * np.array([1.0, 1.0, 1.8]))
    d = discretise(octant_patches(stretched, frame), Resolution(3, 4, 2, 2, 2))
    stats = {}
    FieldOperator(d).volumes["fluid"].geometric_factor(d.fluid.patch, stats)
    assert stats["scaled_jacobian_min_fluid"] > 0.1
    monkeypatch.setattr(patches, "intermediate_radius", lambda frame, O: np.full(len(O), frame.intermediate_radius))
    d = discretise(octant_patches(stretched, frame), Resolution(3, 4, 2, 2, 2))
    with pytest.raises(DegenerateParametrisation, match="fluid patch: det J"):
        FieldOperator(d).volumes["fluid"].geometric_factor(d.fluid.patch)


# The issue-19 hard cases: a network 0.85x and 0.7x as stiff as set 1 stretches its tip past the intermediate sphere
# (half axial diameter 6.50 / 6.92 um at 2 V; R_mid 6.96 um, offset 0.46 um), which folded the former fluid patch
# at 2 V. Measured with the following intermediate surface (mpirun -n 2, load 10-12): both reach 2 V, axial 13.006 /
# 13.832 um, smallest fluid scaled Jacobian 0.223 / 0.217, 166 s / 120 s.
@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.parametrize("factor", [0.85, 0.7])
def test_coupled_iga_run_of_a_softer_cell_reaches_2_V(tmp_path, factor):
    import json
    import subprocess
    import sys
    from pathlib import Path

    from conftest import child_env
    from coupling.scene import load_scene
    from studies.fit import persistence_nm

    root = Path(__file__).resolve().parent.parent
    scene = root / "scenes" / "electrodeformation_iga.toml"
    persistence = persistence_nm(load_scene(scene), factor)
    command = ["mpirun", "-n", "2", sys.executable, "-m", "coupling.run", str(scene),
               "--set", f"material.persistence_nm={persistence}", "--quiet", "--out", str(tmp_path)]
    out = subprocess.run(command, capture_output=True, text=True, cwd=root, env=child_env(OPENBLAS_NUM_THREADS="1"),
                         timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "results.json").read_text())
    assert results.get("stopped") is None and results["steps"][-1]["load"] == pytest.approx(2.0)
    assert results["field"]["scaled_jacobian_min_fluid"] > 0.1
    # softer cells stretch further: beyond the set-1 cell's 12.34 um
    assert results["steps"][-1]["axial_um"] > 12.9


def test_kept_membrane_trace_gives_a_fresh_traces_tractions_and_is_the_trivariate_basis_on_the_face():
    from dataclasses import replace

    from field_iga.traction import membrane_traction
    from shell_iga.quadrature import gauss_quadrature

    membrane, frame, d = _sphere()
    op_module._CACHE.clear()
    _, media = _media(voltage=1.0)
    uv = gauss_quadrature(membrane).uv
    membrane_traction(solve_potential(d, media), uv)  # builds and keeps the trace at the shell's points
    rng = np.random.default_rng(5)
    moved = membrane.with_control_points(membrane.control_points * (1.0 + 0.03 * rng.random(membrane.shape)[..., None]))
    solution = solve_potential(discretise(octant_patches(moved, frame), d.resolution), media)
    kept = membrane_traction(solution, uv)
    assert len(solution.operator.traces) == 1  # the moved membrane's sample took the kept trace
    fresh = membrane_traction(replace(solution, operator=FieldOperator(solution.discretisation)), uv)
    assert all(np.array_equal(kept[k], fresh[k]) for k in fresh)
    # each side's trace is the patch's trivariate spline on its membrane face (interior w = 1, fluid w = 0), and the
    # points are the moved membrane's
    x, xu, xv = moved.derivatives(uv[:, 0], uv[:, 1])[:3]
    assert np.abs(kept["points"] - x).max() < 1e-13 * np.abs(x).max()
    for side, w in (("in", 1.0), ("out", 0.0)):
        phi = solution.values(side, uv[:, 0], uv[:, 1], np.full(len(uv), w))
        assert np.abs(kept[f"phi_{side}"] - phi).max() < 1e-13 * np.abs(phi).max()


def test_kept_fit_basis_gives_the_moved_membranes_tangents_and_refuses_other_knots():
    from field_iga.patches import _on_grid, _refined, offset_layers

    membrane, frame, _ = _sphere()
    rng = np.random.default_rng(7)
    moved = _refined(membrane.with_control_points(
        membrane.control_points * (1.0 + 0.05 * rng.random(membrane.shape)[..., None])), frame.insert)
    A, _, A_u, A_v = frame.fit
    su, sv = frame.samples
    P = moved.control_points.reshape(-1, 3)
    for kept, exact in zip((A @ P, A_u @ P, A_v @ P), moved.derivatives(su, sv)[:3]):
        assert np.abs(kept - exact).max() < 1e-13 * np.abs(exact).max()
    t = np.linspace(0.0, 1.0, 11)
    uu, vv = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
    assert np.abs(_on_grid(moved, t).reshape(-1, 3) - moved.evaluate(uu, vv)).max() < 1e-13 * R
    with pytest.raises(ValueError, match="knots or weights"):
        offset_layers(frame, sphere_octant(R, 2, 7))
