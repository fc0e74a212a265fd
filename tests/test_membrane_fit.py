"""The triangle shell with the IGA field (issue 24, the fourth Table 4 row): the least-squares NURBS fit of the
nodes (coupling.fields.fitted) reproduces its own space exactly and converges to a known NURBS at the cubic's
order p + 1; at rest the fitted patch is the reference patch and the centroid tractions integrate to the IGA
shell's force at the facets' second order; the coupled run reaches 2 V next to the IGA shell's state."""
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as sla
from mpi4py import MPI
from test_coupled_fem_shell import _coupled  # mpirun -n 2 coupling.run, results.json

from coupling.api import load_scene
from coupling.fields.factory import make_field_solver
from coupling.fields.fitted import FIT_CONDITION, FittedMembrane, PatchFit, octant_net, triangle_samples
from coupling.scene import typed
from coupling.scheme import coupled_shell
from shell_fem.mesh import octant_mesh
from shell_iga.geometry import rbc_octant
from shell_iga.nurbs import closest_parameters
from shell_iga.symmetry import symmetry_reduction

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "electrodeformation_fem_shell_iga.toml"
IGA_SCENE = ROOT / "scenes" / "electrodeformation_iga.toml"


def _known_patch(seed=None):
    """A smooth symmetric deformation of the IGA shell's own patch (p = 3, 24 x 24): the control points moved by
    x -> (x (1 + 0.02 z^2), y (1 - 0.01 x^2), z (1 + 0.01 y^2 + 0.005 z^2)) within the symmetric space u = T b
    (0.33 um at most)."""
    K0 = rbc_octant(3, 24)[0]
    P = K0.control_points
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    moved = np.stack([x * (1 + 0.02 * z ** 2), y * (1 - 0.01 * x ** 2), z * (1 + 0.01 * y ** 2 + 0.005 * z ** 2)], -1)
    T = symmetry_reduction(*K0.shape, P)
    b = sla.lsqr(T, (moved - P).ravel(), atol=1e-14, btol=1e-14)[0]
    return K0, K0.with_control_points(P + (T @ b).reshape(P.shape))


def _sampled(K0, K, n):
    """The nodes of the n x n octant triangulation as material points of K0: their places on K0 and on K."""
    uv = closest_parameters(K0, octant_mesh(n).X)
    return K0.evaluate(uv[:, 0], uv[:, 1]), K.evaluate(uv[:, 0], uv[:, 1])


def test_the_fit_recovers_a_patch_of_its_space():
    """Least squares reproduces its own space: a triangulation (n = 24) sampled from a symmetric patch of the fit's
    net (p = 3, 10 x 10) is fitted back to that patch's control points, and the reference points to the reference."""
    reference = rbc_octant(3, 10)[0]
    uv = closest_parameters(reference, octant_mesh(24).X)
    X = reference.evaluate(uv[:, 0], uv[:, 1])
    fit = PatchFit(reference, uv, X)
    assert fit.condition < FIT_CONDITION
    b = np.random.default_rng(24).normal(scale=0.1, size=fit.T.shape[1])
    P = reference.control_points + (fit.T @ b).reshape(reference.control_points.shape)
    known = reference.with_control_points(P)
    assert np.abs(fit.patch(known.evaluate(uv[:, 0], uv[:, 1])).control_points - P).max() < 1e-10
    assert np.array_equal(fit.patch(X).control_points, reference.control_points)


def test_the_fit_converges_to_a_known_nurbs_at_the_cubics_order():
    """A triangulation (n = 48) sampled from a known NURBS the fit's nets do not contain (_known_patch), fitted on
    p = 3 nets of 8, 10, 12 control points per direction: the fitted surface's distance from the known one at
    other material points (n = 80) falls as H^(p+1) (measured 3.79e-3, 8.54e-4, 3.18e-4 um: rates 3.89, 4.43)."""
    K0, K = _known_patch()
    X, x = _sampled(K0, K, 48)
    X_check, x_check = _sampled(K0, K, 80)
    errors = []
    for m in (8, 10, 12):
        reference = rbc_octant(3, m)[0]
        surface = PatchFit(reference, closest_parameters(reference, X), X).patch(x)
        uv = closest_parameters(reference, X_check)
        errors.append(np.linalg.norm(surface.evaluate(uv[:, 0], uv[:, 1]) - x_check, axis=1).max())
    spans = np.array([5, 7, 9])
    rates = np.log(np.array(errors[:-1]) / errors[1:]) / np.log(spans[1:] / spans[:-1])
    assert errors[-1] < 5e-4 and rates.min() > 3.5, (errors, rates)


@pytest.fixture(scope="module")
def fitted():
    scene = typed(load_scene(SCENE))
    model = coupled_shell(scene)[0]
    return scene, model, FittedMembrane(scene, model.quad)


def test_the_net_is_the_finest_the_nodes_determine(fitted):
    """n = 32 (561 nodes): the 13 x 13 net (condition 86), the 14 x 14 one beyond FIT_CONDITION (241; at the 2 V
    state its fitted patch and 15 x 15's gave the fluid patch det J < 0 near the pole)."""
    scene, model, membrane = fitted
    assert membrane.reference.shape == (13, 13) and membrane.fit.condition <= FIT_CONDITION
    finer = octant_net(scene, 14)
    X = model.mesh.X
    assert PatchFit(finer, closest_parameters(finer, X), X).condition > FIT_CONDITION


def test_at_rest_the_fitted_patch_is_the_reference_and_the_samples_are_the_triangles(fitted):
    scene, model, membrane = fitted
    X = model.current_surface(np.zeros(model.n_dof))
    assert np.array_equal(membrane.patch(X).control_points, membrane.reference.control_points)
    points, normals, area = membrane.samples(X, None)
    assert area.sum() == pytest.approx(model.quad.weight.sum(), rel=1e-13)  # a w: the triangles' areas
    # the sampled (u, v) are the centroids' closest points: off the flat triangles by their sag, along the normal
    on_patch = membrane.reference.evaluate(membrane.uv[:, 0], membrane.uv[:, 1])
    gap = on_patch - triangle_samples(X, membrane.triangles)[0]
    tangential = gap - np.einsum("ni,ni->n", gap, normals)[:, None] * normals
    assert np.abs(tangential).max() < 0.05 * np.linalg.norm(gap, axis=1).max() + 1e-6


def _rest_force(path, sets=()):
    scene = typed(load_scene(path, list(sets)))
    model = coupled_shell(scene)[0]
    field = make_field_solver(scene, model.quad, MPI.COMM_SELF).solve(model.current_surface(np.zeros(model.n_dof)),
                                                                       2.0)
    return field.force_z_half()


def test_the_rest_tractions_integrate_to_the_iga_shells_force_at_the_second_order():
    """At rest, 2 V, the IGA field at its defaults: the centroid tractions on the triangles against the IGA shell's
    Gauss points on its own patch (113.009 pN): -0.54 % at n = 16, -0.14 % at n = 32 (ratio 3.9, the facets' area
    deficit as with the FEM field)."""
    iga = _rest_force(IGA_SCENE)
    coarse, fine = (_rest_force(SCENE, [f"discretization.fem_elements_per_edge={n}"]) / iga - 1.0 for n in (16, 32))
    assert abs(coarse) < 6e-3 and abs(coarse / fine) > 3.0, (coarse, fine)


# The IGA shell's 2 V state with the IGA field at its defaults (p = 3, 24 x 24; docs/table4.md, t4_iga_default,
# measured 2026-12-21 and again in the pairing run of docs/fem_shell.md section 6): axial, transverse, polar [um],
# force [pN].
IGA_IGA_2V = {"axial_um": 12.3413, "transverse_um": 5.4587, "polar_um": 2.5133, "force_z_half_pN": 152.12}


@pytest.mark.mpi
def test_the_coarse_coupled_run_reaches_2v_next_to_the_iga_shell(tmp_path):
    """n = 16, 2 V in 4 steps (22 s at load 8): every diameter and the force within 1.5 % of the IGA shell's 2 V
    state (measured 1.01 %, the transverse diameter: n = 16's own shell error, 1.01 % with the FEM field too)."""
    results = _coupled(tmp_path, ["discretization.fem_elements_per_edge=16", "electric.steps=4"], SCENE)
    assert results["mechanics"]["method"] == "fem" and results["field"]["method"] == "iga"
    assert results["field"]["membrane_fit_ctrl_per_dir"] == 9
    final = results["steps"][-1]
    assert final["load"] == 2.0 and final["fixed_point_changes"][-1] < 1e-3
    for key, value in IGA_IGA_2V.items():
        assert abs(final[key] / value - 1.0) < 0.015, (key, final[key], value)
    # benchmarks.membrane_fit on the run's folder (docs/fem_shell.md 6.1's command): the field solved afresh on the
    # converged state pulls with the run's own force to within the fixed point's tolerance; the coarser fits take at
    # most the net asked for, and the finer field has more unknowns
    from benchmarks import membrane_fit

    report = tmp_path / "membrane_fit.json"
    assert membrane_fit.main([str(tmp_path), "--nets", "7", "8", "--out", str(report)]) == 0
    rows = {r["case"]: r for r in json.loads(report.read_text())["rows"]}
    assert set(rows) == {"scene", "net 7", "net 8", "field fine"}
    assert rows["scene"]["net"] == 9 and rows["scene"]["force_change"] == 0.0
    assert abs(rows["scene"]["force_z_half_pN"] / final["force_z_half_pN"] - 1.0) < 1e-3
    assert rows["net 7"]["net"] <= 7 and rows["net 8"]["net"] <= 8
    assert rows["field fine"]["field_n_dof"] > rows["scene"]["field_n_dof"]


@pytest.mark.slow
@pytest.mark.mpi
def test_the_2v_state_of_the_fem_shell_with_the_iga_field_is_the_iga_shells(tmp_path):
    """The scene (n = 32, 16 steps): within 1 % of the IGA shell's 2 V state (measured 0.30 %, the transverse
    diameter); 73 s wall at load 7."""
    final = _coupled(tmp_path, [], SCENE)["steps"][-1]
    assert final["load"] == 2.0
    for key, value in IGA_IGA_2V.items():
        assert abs(final[key] / value - 1.0) < 0.01, (key, final[key], value)
