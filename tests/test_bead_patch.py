"""The tweezers octant polar about the bead axis (shell_iga.bead_patch): the map lies on the Evans-Fung cell and puts
the contact edge on the knot line u = u_e, the fit converges at the spline's order, the symmetry reduction keeps
the octant on its planes, the glued cap is exactly the cap's rows (no band beyond the edge) and the membrane is
clamped there, the reduced residual and tangent are the energy's derivatives."""
from pathlib import Path

import numpy as np
import pytest

from shell_iga.assembly import TERMS
from shell_iga.bead import bead_axis_bead_model
from shell_iga.bead_patch import bead_axis_map, bead_axis_octant, bead_axis_symmetry, edge_angle, edge_knot
from shell_iga.constitutive import PARAMETER_SETS
from shell_iga.geometry import RBC_RADIUS, evans_fung_profile
from shell_iga.newton import NewtonOptions, follow_load_path

SET1 = PARAMETER_SETS["set1"]
D = 1.1
SCENE = Path(__file__).resolve().parent.parent / "scenes" / "optical_tweezers.toml"


@pytest.mark.parametrize("diameter", [1.1, 2.0])
def test_the_map_lies_on_the_cell_and_its_edge_on_the_contact_circle(diameter):
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 1, 500), rng.uniform(0, 1, 500)
    X = bead_axis_map(u, v, diameter)
    # eq. 52: the distance from the cell's axis x is r = sqrt(y^2 + z^2), the half-thickness |x| = f(r)
    assert np.abs(X[:, 0] - evans_fung_profile(np.hypot(X[:, 1], X[:, 2]))).max() < 1e-12
    edge = bead_axis_map(np.full(200, edge_knot(diameter)), np.linspace(0, 1, 200), diameter)
    assert np.abs(np.hypot(edge[:, 0], edge[:, 1]) - diameter / 2).max() < 1e-12
    assert edge[:, 2].min() > RBC_RADIUS / 2  # the bead's side of the cell, not the dimple


def test_the_edge_angle_is_the_first_crossing():
    psi = np.linspace(0, np.pi / 2, 9)
    theta = edge_angle(psi, D)
    inner = bead_axis_map(np.full(9, 0.999 * edge_knot(D)), psi / (np.pi / 2), D)
    assert np.all(np.hypot(inner[:, 0], inner[:, 1]) < D / 2)
    assert theta[-1] == pytest.approx(np.arcsin(D / 2 / RBC_RADIUS), abs=1e-13)  # on the rim circle x = 0


@pytest.mark.parametrize("p", [3, 4])
def test_the_fit_converges_at_the_spline_order(p):
    errors = [bead_axis_octant(p, m, m, D)[2] for m in (8, 16, 32)]
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(rates > p + 1 - 0.5), (errors, rates)


@pytest.fixture(scope="module")
def patch():
    surface, u_e, error = bead_axis_octant(3, 6, 6, D, n_cap=2)
    return surface, u_e


def test_the_symmetry_keeps_the_octant_on_its_planes_and_perpendicular_to_them(patch):
    surface, _ = patch
    T = bead_axis_symmetry(*surface.shape, surface.control_points)
    rng = np.random.default_rng(2)
    moved = surface.with_control_points(surface.control_points.reshape(-1) + 0.05 * T @ rng.normal(size=T.shape[1]))
    t = np.linspace(0.0, 1.0, 37)
    for s in (surface, moved):
        for u, v, k in ((t, 0 * t, 1), (t, 0 * t + 1, 0), (0 * t + 1, t, 2)):  # y = 0, x = 0, z = 0
            x, xu, xv = s.derivatives(u, v)[:3]
            assert np.abs(x[:, k]).max() < 1e-13
            across = xv if k < 2 else xu  # the derivative across the plane is normal to it
            others = [j for j in range(3) if j != k]
            assert np.abs(across[:, others]).max() < 1e-12 * np.abs(across).max()
        pole, pu, pv = s.derivatives(0 * t, t)[:3]
        assert np.abs(pole[:, :2]).max() < 1e-13 and np.ptp(pole[:, 2]) < 1e-13  # one point on the z axis
        assert s is moved or np.abs(pole[:, 2] - RBC_RADIUS).max() < 1e-13  # the tip, exactly
        assert np.abs(pu[:, 2]).max() < 1e-12  # its tangent plane horizontal


def displacement_at_the_edge(model, surface, u_e, a):
    """The displacement and its derivatives along u and v just outside the contact edge, at 41 points along it."""
    v = np.linspace(0, 1, 41)
    u = np.full(41, u_e * (1 + 1e-13))
    return tuple(x - X for x, X in zip(model.current_surface(a).derivatives(u, v)[:3], surface.derivatives(u, v)[:3]))


def displacement_beyond_the_edge(model, surface, u_e, a):
    """The displacement at 50 points along the edge inside the first knot span beyond it."""
    breaks = np.unique(surface.knots[0])
    u, v = np.full(50, u_e + 0.3 * (breaks[breaks > u_e][0] - u_e)), np.linspace(0, 1, 50)
    return model.current_surface(a).evaluate(u, v) - surface.evaluate(u, v)


@pytest.fixture(scope="module")
def model(patch):
    surface, u_e = patch
    return bead_axis_bead_model(surface, SET1, TERMS, u_e)


@pytest.fixture(scope="module")
def deformed(model):
    a = 0.02 * np.random.default_rng(3).normal(size=model.n_dof)
    assert model.feasible(a)
    return a


def test_the_cap_moves_rigidly_and_nothing_beyond_it(model, patch, deformed):
    surface, u_e = patch
    rng = np.random.default_rng(4)
    v = rng.uniform(0, 1, 2000)
    u = rng.uniform(0, u_e, 2000)
    displacement = model.current_surface(deformed).evaluate(u, v) - surface.evaluate(u, v)
    w = model.bead_displacement(deformed)
    assert np.abs(displacement[:, 2] - w).max() < 1e-10
    assert np.abs(displacement[:, :2]).max() < 1e-10
    # the glued set is the cap's rows: the n_cap spans' and the p functions that reach into them, nothing more
    n_v = surface.shape[1]
    rows = np.unique(model.rigid // n_v)
    assert np.array_equal(rows, np.arange(2 + 3))
    assert np.array_equal(model.rigid, np.arange(5 * n_v))
    # no band: just beyond the edge the membrane moves on its own
    assert np.ptp(displacement_beyond_the_edge(model, surface, u_e, deformed)[:, 2]) > 1e-4


def test_the_membrane_is_clamped_at_the_contact_edge(model, patch, deformed):
    """C1 across the knot u_e: from outside, the displacement and its derivative across the edge are the bead's."""
    surface, u_e = patch
    _, xu, xv = displacement_at_the_edge(model, surface, u_e, deformed)
    assert np.abs(xu).max() < 1e-9 and np.abs(xv).max() < 1e-9


def test_the_bead_carries_a_quarter_of_the_force(model):
    expected = np.zeros(model.n_dof)
    expected[model.bead_dof] = 0.25
    assert np.abs(model.reduced_load - expected).max() < 1e-15


# the reduced model's finite-difference checks of test_model, on the bead-axis reduction (fixtures model, deformed)
from test_model import (test_reduced_residual_is_minus_the_energy_gradient,  # noqa: E402, F401
                        test_reduced_tangent_is_the_residual_derivative, test_reduced_tangent_is_symmetric)


# and the bead dof's own check (fixtures model, deformed here)
from test_bead import test_the_bead_dof_is_the_work_conjugate_of_its_force  # noqa: E402, F401


def test_the_reaction_equals_the_force_and_the_cap_is_rigid_at_equilibrium(model, patch):
    surface, u_e = patch
    options = NewtonOptions(residual_rtol=1e-13, increment_rtol=1e-13, residual_atol=1e-11)
    (load, a, _), = follow_load_path(model, np.zeros(model.n_dof), [40.0], options=options)
    assert 4 * model.reaction_resultant(a) == pytest.approx(load, rel=1e-12)
    rng = np.random.default_rng(5)
    u, v = rng.uniform(0, u_e, 1000), rng.uniform(0, 1, 1000)
    dz = (model.current_surface(a).evaluate(u, v) - surface.evaluate(u, v))[:, 2]
    assert np.ptp(dz) < 1e-10 and model.bead_displacement(a) > 0.1
    (_, _, info), = follow_load_path(model, np.zeros(model.n_dof), [12.5], options=options)
    r = np.array(info.residual_history)
    r = r[r > 1e-11 * r[0]]  # above round-off (about 1e-13 relative here)
    orders = np.log(r[2:] / r[0]) / np.log(r[1:-1] / r[0])
    assert orders[-1] > 1.8  # Newton quadratic on the reduction


def test_contact_knot_is_the_rigid_contacts_and_a_coarse_fit_names_the_net():
    from coupling.model import membrane_patch
    from coupling.scene import SceneError, load_scene

    with pytest.raises(SceneError, match=r"^discretization\.grade_toward = 'contact_knot': is the rigid contact's"):
        load_scene(SCENE, ["discretization.grade_toward='contact_knot'"])
    # 5 control points at p = 3 (2 outer spans) miss the guard on either knot map (0.076 um with the edge zone, 0.084
    # on equal spans); 7 fit on equal spans (tests/test_bead_coarse.py)
    s = load_scene(SCENE, ["tweezers.contact='rigid'", "discretization.grade_toward='contact_knot'",
                           "discretization.ctrl_per_dir=5"])
    with pytest.raises(SceneError, match=r"^discretization\.ctrl_per_dir = 5: with degree 3 the Evans-Fung surface"):
        membrane_patch(s)


def test_a_contact_knot_run_moves_the_cap_with_the_bead(tmp_path):
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "coupling.run", str(SCENE), "--set", "tweezers.contact='rigid'",
                          "--set", "discretization.grade_toward='contact_knot'", "--set",
                          "discretization.ctrl_per_dir=9", "--set", "tweezers.steps=2", "--set",
                          "tweezers.force_pN=50", "--set", "output.surface_samples_per_element=0", "--out",
                          str(tmp_path), "--quiet"], capture_output=True, text=True, cwd=SCENE.parent.parent)
    assert out.returncode == 0, out.stderr
    results = json.loads((tmp_path / "results.json").read_text())
    for step in results["steps"]:
        # the tip is the pole, in the cap: the axial diameter is twice the rim radius plus the bead's travel
        assert step["axial_um"] == pytest.approx(2 * (RBC_RADIUS + step["bead_displacement_um"]), abs=1e-9)
        assert step["contact_reaction_pN"] == pytest.approx(step["load"], rel=1e-6)
