"""field_iga: the pure-IGA field on volumetric NURBS patches that share the membrane patch (paper Sec. 3).

Mathematical truths: partition of unity of each patch's basis, conformity of the patch faces with the membrane, the
symmetry planes and the box, det J > 0 at every quadrature point, and measured convergence rates against the exact
single-shell sphere (field_fem.sphere) with the sphere scene's box Dirichlet data.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from field_fem import units
from field_fem.sphere import table3_sphere
from field_iga.assembly import stiffness_blocks
from field_iga.norms import jump_l2_error, l2_error
from field_iga.patches import DegenerateParametrisation, fluid_frame, octant_patches
from field_iga.potential import Media, solve_potential
from field_iga.space import Resolution, basis_at, discretise
from field_iga.traction import membrane_traction
from shell_iga.geometry import rbc_octant, sphere_octant
from shell_iga.quadrature import gauss_quadrature

ROOT = Path(__file__).resolve().parent.parent
SPHERE_BOX = (12.0, 12.0, 12.0)
RBC_BOX = (25.0, 25.0, 10.0)


def _sphere_patches(ctrl=3):
    membrane = sphere_octant(3.91, 2, ctrl)
    return octant_patches(membrane, fluid_frame(membrane, SPHERE_BOX))


def _sphere_solution(p, factor, ctrl=3):
    exact = table3_sphere()
    d = discretise(_sphere_patches(ctrl), Resolution(p, 2, 2, 2, 2, 1.0, elements_offset=1).scaled(factor))
    media = Media(exact.sigma_in, exact.sigma_out, exact.membrane_admittance, exact.eps_in, exact.eps_out)
    return exact, solve_potential(d, media, {k: exact.phi_out for k in ("top", "outer_x", "outer_y")})


def _sphere_errors(p, factor):
    exact, sol = _sphere_solution(p, factor)
    e_in, e_out, e_jump = l2_error(sol, "in", exact.phi_in), l2_error(sol, "out", exact.phi_out), \
        jump_l2_error(sol, exact.jump)
    return sol.discretisation.n_dof, np.array([e_in[0] / e_in[1], e_out[0] / e_out[1], e_jump[0] / e_jump[1]])


def test_field_iga_imports_neither_gmsh_nor_dolfinx():
    code = ("import sys, field_iga.patches, field_iga.space, field_iga.quadrature, field_iga.assembly, "
            "field_iga.operator, field_iga.potential, field_iga.traction, field_iga.norms, field_iga.output; "
            "print([m for m in ('gmsh', 'dolfinx', 'ufl', 'petsc4py', 'mpi4py', 'meshes') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("side", ["in", "out"])
@pytest.mark.parametrize("p", [2, 3])
def test_basis_is_a_partition_of_unity_and_parametric_gradients_sum_to_zero(side, p):
    d = discretise(_sphere_patches(), Resolution(p, 3, 2, 2, 2))
    rng = np.random.default_rng(0)
    u, v, w = rng.random((3, 200))
    _, N, dN = basis_at(d.sides[side], u, v, w)
    assert np.allclose(N.sum(axis=1), 1.0, atol=1e-13)
    assert np.allclose(dN.sum(axis=1), 0.0, atol=1e-10)


@pytest.mark.parametrize("membrane", [sphere_octant(3.91, 2, 12), rbc_octant(3, 24)[0]], ids=["sphere", "rbc"])
def test_patch_faces_conform_to_membrane_planes_and_box(membrane):
    box = SPHERE_BOX if membrane.degree == (2, 2) else RBC_BOX
    P = octant_patches(membrane, fluid_frame(membrane, box))
    t = np.linspace(0.0, 1.0, 23)
    u, v = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
    S = membrane.evaluate(u, v)
    # the membrane is a face of each patch, at the same (u, v): interior w = 1, fluid w = 0
    assert np.abs(P.interior.map(u, v, np.ones_like(u))[0] - S).max() < 1e-12
    assert np.abs(P.fluid.map(u, v, np.zeros_like(u))[0] - S).max() < 1e-12
    # the fluid's w = 1 face is the far box faces: every point on one of x = Lx, y = Ly, z = Lz, inside the box
    B = P.fluid.map(u, v, np.ones_like(u))[0]
    on_face = np.isclose(B, box, rtol=0, atol=1e-12).any(axis=1)
    assert on_face.all() and (B >= -1e-12).all() and (B <= np.array(box) + 1e-12).all()
    # symmetry faces: v = 0 on z = 0, v = 1 on y = 0, u = 1 on x = 0, u = 0 on the x axis; interior w = 0 the centre
    for patch in (P.interior, P.fluid):
        w = np.broadcast_to(t[:, None], (23, 23)).ravel()
        assert np.abs(patch.map(u, np.zeros_like(u), w)[0][:, 2]).max() < 1e-12
        assert np.abs(patch.map(u, np.ones_like(u), w)[0][:, 1]).max() < 1e-12
        assert np.abs(patch.map(np.ones_like(u), v, w)[0][:, 0]).max() < 1e-12
        assert np.abs(patch.map(np.zeros_like(u), v, w)[0][:, 1:]).max() < 1e-12
    assert np.abs(P.interior.map(u, v, np.zeros_like(u))[0]).max() == 0.0


@pytest.mark.parametrize("membrane", [sphere_octant(3.91, 2, 12), rbc_octant(3, 24)[0]], ids=["sphere", "rbc"])
def test_det_J_positive_at_every_quadrature_point(membrane):
    box = SPHERE_BOX if membrane.degree == (2, 2) else RBC_BOX
    d = discretise(octant_patches(membrane, fluid_frame(membrane, box)), Resolution(2, 4, 2, 2, 2))
    stats = {}
    for ps in (d.interior, d.fluid):
        stiffness_blocks(ps, 1.0, stats=stats)
    assert stats["det_J_min_interior"] > 0 and stats["det_J_min_fluid"] > 0


def test_degenerate_parametrisation_is_refused():
    membrane = sphere_octant(3.91, 2, 3)
    with pytest.raises(DegenerateParametrisation, match="intermediate radius"):
        fluid_frame(membrane, SPHERE_BOX, intermediate_radius=3.0)
    # a membrane pushed beyond the box (radius 12.5 um, box 12 um) folds the fluid patch: det J < 0 is refused (one
    # beyond the intermediate sphere, 2.2x, is carried since the intermediate surface follows it)
    frame = fluid_frame(membrane, SPHERE_BOX)
    swollen = membrane.with_control_points(membrane.control_points * 3.2)
    d = discretise(octant_patches(swollen, frame), Resolution(2, 2, 2, 2, 2))
    with pytest.raises(DegenerateParametrisation, match="fluid patch: det J"):
        stiffness_blocks(d.fluid, 1.0)


# Measured (2-core machine): relative L2 errors (interior, fluid, jump) at 2 f elements per direction and family;
# p = 2: f = 2 -> 4 rates 3.3, 3.2, 3.2; p = 3: f = 2 -> 4 rates 4.5, 3.1, 3.5 and f = 4 -> 6 (slow test)
# 4.2, 3.9, 3.8; p = 4: f = 2 -> 4 rates 5.6, 3.3, 4.2 (still pre-asymptotic in the fluid's far layer).
# The fluid's p + 1 = 4 for p = 3 is asserted where it is reached, f = 4 -> 6 (slow: 34 s at load 7.8; measured
# 4.15, 3.92, 3.82); at f = 2 -> 4 the fluid's 3.14 is pre-asymptotic, held to that, not to 2.9.
@pytest.mark.parametrize("p, factors, minimum", [(2, (2, 4), (3.0, 3.0, 3.0)), (3, (2, 4), (4.0, 3.1, 3.3))])
def test_sphere_convergence_rates(p, factors, minimum):
    (n0, e0), (n1, e1) = (_sphere_errors(p, f) for f in factors)
    rates = np.log(e0 / e1) / np.log(factors[1] / factors[0])
    assert np.all(rates > minimum), (p, rates, e0, e1)


@pytest.mark.slow
@pytest.mark.parametrize("p, factors, minimum", [(3, (4, 6), (4.0, 3.85, 3.75)), (4, (2, 4), (5.0, 3.0, 4.0))])
def test_sphere_convergence_rates_fine(p, factors, minimum):
    test_sphere_convergence_rates(p, factors, minimum)


def _traction_error(p, factor):
    exact, sol = _sphere_solution(p, factor, ctrl=12)
    membrane = sol.discretisation.patches.membrane
    q = gauss_quadrature(membrane)
    s = membrane_traction(sol, q.uv)
    a = q.weight * np.linalg.norm(np.cross(*membrane.derivatives(q.uv[:, 0], q.uv[:, 1])[1:3]), axis=1)
    f = exact.traction(s["points"])
    assert np.abs(np.linalg.norm(s["points"], axis=1) - 3.91).max() < 1e-12
    return np.sqrt(a @ np.sum((s["traction"] - f) ** 2, axis=1) / (a @ np.sum(f ** 2, axis=1)))


def test_sphere_traction_at_shell_points_converges():
    e = [_traction_error(2, f) for f in (1, 2)]
    assert e[1] < 0.0075 and e[0] / e[1] > 3.5, e


# ---- electric.method = "iga" through coupling (the field-only scenes) ----

def _run_scene(tmp_path, scene, ranks=1, extra=()):
    from conftest import child_env

    command = [sys.executable, "-m", "coupling.run", str(ROOT / "scenes" / scene), *extra, "--out", str(tmp_path)]
    if ranks > 1:
        command = ["mpirun", "-n", str(ranks)] + command
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=child_env(), timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    import json

    return json.loads((tmp_path / "results.json").read_text())


SMALL_SPHERE = ("--set", "field_iga.degree=3", "--set", "field_iga.elements_uv=4", "--set",
                "field_iga.elements_interior=4", "--set", "field_iga.elements_near=4", "--set",
                "field_iga.elements_far=4", "--set", "field_iga.far_ratio=1.0", "--set", "field_iga.elements_offset=2")


@pytest.mark.mpi
def test_sphere_scene_with_iga_method_writes_the_fem_outputs_under_two_ranks(tmp_path):
    results = _run_scene(tmp_path, "sphere_field_iga.toml", ranks=2, extra=SMALL_SPHERE)
    field, step = results["field"], results["steps"][0]
    assert field["method"] == "iga" and field["n_dof"] == 1653 and field["ranks"] == 2
    assert {"assembly_s", "linear_solve_s", "mesh_s", "solve_s", "traction_s"} <= set(field)
    # measured 0.050 % (P2 FEM at h = 0.6 um: 0.69 %)
    assert step["traction_rel_l2"] < 1e-3 and step["jump_rel_l2"] < 2e-4
    header = (tmp_path / "membrane_001.csv").read_text().splitlines()[0]
    assert header == "x_um,y_um,z_um,nx,ny,nz,jump_re_V,jump_im_V,fx_Pa,fy_Pa,fz_Pa"
    table = np.loadtxt(tmp_path / "membrane_001.csv", delimiter=",", skiprows=1)
    assert table.shape == (10 * 10 * 9, 11) and np.isfinite(table).all()
    assert (tmp_path / "potential_001.vtu").stat().st_size > 10000


def test_scene_rejects_an_unknown_method():
    from coupling.scene import SceneError, load_scene

    with pytest.raises(SceneError, match="electric.method"):
        load_scene(ROOT / "scenes" / "sphere_field.toml", ["electric.method=bem"])
    scene = load_scene(ROOT / "scenes" / "sphere_field_iga.toml", ["field_iga.degree=4"])
    assert scene["electric"]["method"] == "iga" and scene["field_iga"]["degree"] == 4


# ---- the RBC at rest between the electrodes (Robin electrode, insulating walls, Phi = V/2 on z = 0) ----
FEM_FORCE_AT_REST = 113.04  # pN, the FEM field's converged half-cell force at 2 V (P2, h -> 0)


def _rbc_force(resolution):
    f = 5e5
    membrane, _ = rbc_octant(3, 24)
    patches = octant_patches(membrane, fluid_frame(membrane, RBC_BOX))
    media = Media(units.complex_conductivity(0.5, 60, f), units.complex_conductivity(0.05, 80, f),
                  units.admittance(0, 0.01, f), units.permittivity(60), units.permittivity(80),
                  units.admittance(0, 0.144, f), 2.0)
    sol = solve_potential(discretise(patches, resolution), media)
    q = gauss_quadrature(membrane)
    s = membrane_traction(sol, q.uv)
    a = q.weight * np.linalg.norm(np.cross(*membrane.derivatives(q.uv[:, 0], q.uv[:, 1])[1:3]), axis=1)
    return 4.0 * float(a @ s["traction"][:, 2]), sol


def test_rbc_at_rest_half_cell_force_matches_the_converged_fem_value():
    # measured 113.01 pN with 3106 unknowns (p = 3); fluid cells' smallest scaled Jacobian 0.23, interior 0.06
    force, sol = _rbc_force(Resolution(3, 8, 3, 3, 3, elements_offset=2))
    assert abs(force - FEM_FORCE_AT_REST) < 2e-3 * FEM_FORCE_AT_REST, force
    assert sol.stats["det_J_min_interior"] > 0 and sol.stats["det_J_min_fluid"] > 0
    assert sol.stats["scaled_jacobian_min_fluid"] > 0.2


def test_coupled_scene_runs_with_the_iga_field(tmp_path):
    # the staggered scheme needs nothing but solve(surface, load) -> MembraneField: measured 2 steps to 1.2 V in
    # 3 and 4 fixed-point iterations, axial 8.401 -> 9.565 um, F_z(half) 46.9 pN (shell p = 2, 8 x 8)
    from conftest import child_env
    import json

    command = [sys.executable, "-m", "coupling.run", str(ROOT / "scenes" / "electrodeformation_iga.toml"),
               "--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
               "--set", "electric.steps=2", "--set", "electric.voltage_V=1.2",
               "--set", "field_iga.degree=2", "--set", "field_iga.elements_uv=6", "--set",
               "field_iga.elements_interior=2", "--set", "field_iga.elements_near=2", "--set",
               "field_iga.elements_far=2", "--set", "field_iga.elements_offset=1", "--quiet", "--out", str(tmp_path)]
    out = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=child_env(OPENBLAS_NUM_THREADS="1"),
                         timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((tmp_path / "results.json").read_text())
    steps = results["steps"]
    assert results["field"]["method"] == "iga" and len(steps) == 2
    assert 2 * 3.91 < steps[0]["axial_um"] < steps[1]["axial_um"]
    assert 0 < steps[0]["force_z_half_pN"] < steps[1]["force_z_half_pN"]
    assert (tmp_path / "potential_002.vtu").exists() and (tmp_path / "membrane_002.csv").exists()
    # the run's totals split the IGA solve into its assembly and its direct solve, each inside solve_s
    timings = results["timings"]
    assert 0 < timings["assembly_s"] and 0 < timings["linear_solve_s"]
    assert timings["assembly_s"] + timings["linear_solve_s"] <= timings["solve_s"]
    assert sum(s["assembly_s"] for s in steps) == pytest.approx(timings["assembly_s"])
    # what makes it a coupled solution (issue 22, item 20): the final shell state is in equilibrium under the
    # tractions of the field on that very state, to the fixed point's tolerance (1e-3 on the net's change);
    # measured |r| / |q| = 4.3e-4, where the unloaded cell under the same loads has |r| = |q|
    from mpi4py import MPI

    from coupling.scheme import CoupledRun

    run = CoupledRun(results["scene"], MPI.COMM_SELF)
    with np.load(tmp_path / "state.npz") as state:
        a = state["a"]
    field = run.field.solve(run.model.current_surface(a), 1.2)
    loads = run.shell_loads(a, field)
    r = run.model.with_load_pattern(loads).residual(a, 1.0)
    ratio = np.linalg.norm(r) / np.linalg.norm(run.model.T_t @ loads)
    assert ratio < 2e-3
    # the force reported is the last iterate's field, the state's own to the same tolerance (measured 1.1e-4)
    assert field.force_z_half() == pytest.approx(steps[-1]["force_z_half_pN"], rel=1e-3)


def test_membrane_patch_is_fitted_once_per_net_and_a_bad_grading_is_refused_on_every_call():
    from coupling.model import membrane_patch
    from coupling.scene import SceneError, load_scene

    scene = load_scene(ROOT / "scenes" / "rbc_field.toml", [])
    patch, error = membrane_patch(scene)
    d = scene["discretization"]
    fitted, fit_error = rbc_octant(d["degree"], d["ctrl_per_dir"])  # the scene's net is uniform
    assert membrane_patch(scene)[0] is patch and np.array_equal(patch.control_points, fitted.control_points)
    assert error == fit_error
    other = membrane_patch(load_scene(ROOT / "scenes" / "rbc_field.toml", ["discretization.ctrl_per_dir=12"]))[0]
    assert other.shape == (12, 12)
    # the optical tweezers scene's grading on p = 2, 8 x 8 fits the meridian to 0.31 um: refused, kept or not
    bad = load_scene(ROOT / "scenes" / "optical_tweezers.toml", ["discretization.degree=2",
                                                                 "discretization.ctrl_per_dir=8"])
    for _ in range(2):
        with pytest.raises(SceneError, match="discretization.grading_ratio"):
            membrane_patch(bad)
