"""The glued rigid bead (shell_iga.bead): the contact region moves as one body, the bead carries F, the reduced
residual and tangent are the energy's derivatives; the contact-edge knots and the held grading."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shell_iga.assembly import TERMS
from shell_iga.bead import RigidBeadModel, rigid_bead_model, rigid_control_points
from shell_iga.constitutive import PARAMETER_SETS
from shell_iga.geometry import contact_edge_parameters, contact_grading, rbc_octant
from shell_iga.loads import tweezers_contact
from shell_iga.newton import LoadStepError, NewtonOptions, follow_load_path
from shell_iga.nurbs import EdgeGrading, graded_breaks, held_ratio

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "optical_tweezers.toml"
SET1 = PARAMETER_SETS["set1"]
D = 1.1


@pytest.fixture(scope="module")
def model():
    surface = rbc_octant(3, 11, grading=contact_grading(D, 8.0))[0]
    return rigid_bead_model(surface, SET1, TERMS, D)


@pytest.fixture(scope="module")
def pulled(model):
    """Equilibrium at 60 pN, Newton to round-off."""
    options = NewtonOptions(residual_rtol=1e-13, increment_rtol=1e-13, residual_atol=1e-11)
    (load, a, info), = follow_load_path(model, np.zeros(model.n_dof), [60.0], options=options)
    return load, a


def points_in_contact(surface, n=4001, seed=7):
    """Reference points of the contact region x^2 + y^2 <= (D/2)^2 near the tip, sampled at random in (u, v) over
    the parameter box that holds it, independently of the contact quadrature."""
    u_e, v_e = contact_edge_parameters(D)
    rng = np.random.default_rng(seed)
    u = rng.uniform(u_e - 0.05, 1.0, n)
    v = rng.uniform(v_e - 0.05, 1.0, n)
    X = surface.evaluate(u, v)
    inside = X[:, 0] ** 2 + X[:, 1] ** 2 <= (D / 2) ** 2
    assert inside.sum() > n / 4
    return u[inside], v[inside]


def test_the_contact_region_moves_rigidly_with_the_bead(model, pulled):
    load, a = pulled
    u, v = points_in_contact(model.surface)
    displacement = model.current_surface(a).evaluate(u, v) - model.surface.evaluate(u, v)
    w = model.bead_displacement(a)
    assert w > 0.1  # the bead is pulled out along +z
    assert np.ptp(displacement[:, 2]) < 1e-10
    assert np.abs(displacement[:, 2] - w).max() < 1e-10
    assert np.abs(displacement[:, :2]).max() < 1e-10


def test_every_function_active_on_the_contact_is_glued(model):
    u, v = points_in_contact(model.surface)
    ctrl, R = model.surface.basis(u, v, nders=0)[:2]
    assert np.all(np.isin(ctrl[R > 0], model.rigid))


def test_the_bead_carries_a_quarter_of_the_force_per_octant(model):
    expected = np.zeros(model.n_dof)
    expected[model.bead_dof] = 0.25
    assert np.abs(model.reduced_load - expected).max() < 1e-15


def test_the_contact_reaction_equals_the_bead_force(model, pulled):
    load, a = pulled
    assert 4 * model.reaction_resultant(a) == pytest.approx(load, rel=1e-12)
    # the nodal z reactions of the glued points add up to the same resultant (the dofs tied to them carry none)
    assert 4 * model.contact_reactions(a)[:, 2].sum() == pytest.approx(load, rel=1e-12)


@pytest.fixture(scope="module")
def deformed(model):
    a = 0.02 * np.random.default_rng(3).normal(size=model.n_dof)
    assert model.feasible(a)
    return a


# the reduced model's finite-difference checks of test_model, on the rigid reduction (fixtures model, deformed here)
from test_model import (test_reduced_residual_is_minus_the_energy_gradient,  # noqa: E402, F401
                        test_reduced_tangent_is_the_residual_derivative, test_reduced_tangent_is_symmetric)


def test_the_bead_dof_is_the_work_conjugate_of_its_force(model, deformed):
    """Along w alone: -dW/dw = F/4 - (the z forces of the glued points), and its derivative is the tangent's."""
    h, load = 1e-6, 40.0
    d = np.zeros(model.n_dof)
    d[model.bead_dof] = 1.0
    fd = (model.energy(deformed + h * d, load) - model.energy(deformed - h * d, load)) / (2 * h)
    assert -model.residual(deformed, load) @ d == pytest.approx(fd, rel=1e-6)
    assert model.residual(deformed, load)[model.bead_dof] == pytest.approx(
        load / 4 - model.reaction_resultant(deformed), rel=1e-12)
    K = model.tangent(deformed, load)
    fd = -(model.residual(deformed + h * d, load) - model.residual(deformed - h * d, load)) / (2 * h)
    Kd = K.sparse @ d + sum(c * v * (v @ d) for c, v in K.rank_one)
    assert np.linalg.norm(Kd - fd) < 1e-6 * np.linalg.norm(fd)


def test_newton_converges_quadratically_on_the_rigid_bead(model):
    options = NewtonOptions(residual_rtol=1e-13, increment_rtol=1e-13, residual_atol=1e-11)
    (_, _, info), = follow_load_path(model, np.zeros(model.n_dof), [12.5], options=options)
    r = np.array(info.residual_history)
    r = r[r > 1e-9 * r[0]]  # above round-off
    # the last three steps: log r_{k+1} / log r_k about 2 once in the quadratic regime
    orders = np.log(r[2:] / r[0]) / np.log(r[1:-1] / r[0])
    assert orders[-1] > 1.8


def test_rigid_set_is_the_traction_load_support(model):
    """The traction pattern and the glued set live on the same control points: those whose functions meet C."""
    surface = model.surface
    contact = tweezers_contact(surface, D)
    from shell_iga.loads import tweezers_loads

    q = tweezers_loads(surface, 1.0, contact=contact).reshape(-1, 3)
    assert np.array_equal(np.flatnonzero(q[:, 2] > 0), rigid_control_points(contact))
    assert isinstance(model, RigidBeadModel)


def test_edge_grading_is_nested_uniform_on_its_zone_and_smooth():
    grading = EdgeGrading(0.835, ratio=8.0, margin=1.0)
    coarse = grading.breaks(8)
    for k in (1, 2):
        assert np.allclose(grading.breaks(8 * 2 ** k)[:: 2 ** k], coarse, rtol=0, atol=1e-15)
    breaks = grading.breaks(64)
    spans = np.diff(breaks)
    t_c = 0.835 - (1 - 0.835)
    zone = breaks[:-1] >= t_c - 1e-12
    assert np.ptp(spans[zone]) < 1e-12
    assert spans[0] / spans[zone][0] == pytest.approx(8.0, rel=0.05)  # the map's ratio, to O(h)

    def jump(m):  # the largest relative change between neighbouring spans
        spans = np.diff(grading.breaks(m))
        return np.abs(np.diff(spans) / spans[1:]).max()

    assert jump(128) / jump(64) == pytest.approx(0.5, rel=0.05)  # a C1 map: neighbouring spans differ by O(h)


def test_held_ratio_keeps_the_shortest_span():
    for m, m0, ratio in ((13, 7, 32.0), (37, 7, 64.0), (21, 9, 16.0)):
        r = held_ratio(m, m0, ratio)
        assert np.diff(graded_breaks(m, r))[-1] == pytest.approx(np.diff(graded_breaks(m0, ratio))[-1], rel=1e-9)
    assert held_ratio(7, 7, 32.0) == pytest.approx(32.0, rel=1e-9)
    assert held_ratio(10, 7, 1.5) == 1.0  # uniform spans already that short
    with pytest.raises(ValueError, match="n_spans"):
        held_ratio(4, 7, 32.0)


def test_contact_edge_parameters_lie_on_the_contact_circle():
    surface = rbc_octant(3, 12)[0]
    u_e, v_e = contact_edge_parameters(D)
    x_meridian = surface.evaluate(u_e, 1.0)[0]
    x_rim = surface.evaluate(1.0, v_e)[0]
    assert x_rim[1] == pytest.approx(D / 2, abs=1e-12)  # the rim and the azimuth are exact
    assert x_meridian[0] == pytest.approx(D / 2, abs=1e-3)  # the fitted meridian, within its fit error


def test_tip_collapse_names_the_tip_area_change():
    from coupling.mechanics import tip_collapse
    from shell_iga.model import tweezers_model

    surface = rbc_octant(3, 8)[0]
    model = tweezers_model(surface, SET1)
    # a uniform contraction x = X / 2: every area element, the tip's among them, shrinks to a quarter
    a = np.linalg.lstsq(model.T.toarray(), -0.5 * model.X, rcond=None)[0]
    assert np.allclose(model.displacement(a), -0.5 * model.X, atol=1e-12)
    message = tip_collapse(model, LoadStepError("load step to 150 failed", 137.5, a))
    assert "compressed toward its collapse" in message and "tip area change -75% at 137.5 pN" in message
    assert "\n" not in message
    # a mild contraction x = 0.95 X (area -10 %) is not blamed on the tip: the message only says what its area did
    a = np.linalg.lstsq(model.T.toarray(), -0.05 * model.X, rcond=None)[0]
    message = tip_collapse(model, LoadStepError("load step to 150 failed", 137.5, a))
    assert "collapse" not in message and "tip area change -10% at 137.5 pN" in message


def test_an_unknown_contact_is_refused_naming_the_key():
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(SCENE), "--set", "tweezers.contact=glued",
                          "--out", "/tmp/never_written_bead", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "tweezers.contact = 'glued'" in lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("contact", ["traction", "rigid"])
def test_the_refined_default_scene_reaches_200_pN(tmp_path, contact):
    import json

    extra = [] if contact == "traction" else ["--set", "tweezers.contact='rigid'", "--set",
                                              "discretization.grade_toward='contact_edge'", "--set",
                                              "discretization.grading_ratio=8"]
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(SCENE), "--set", "discretization.ctrl_per_dir=24",
                          *extra, "--set", "output.surface_samples_per_element=0", "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    steps = json.loads((tmp_path / "results.json").read_text())["steps"]
    assert steps[-1]["load"] == 200.0


@pytest.mark.parametrize("override, key", [
    ("discretization.grading_ctrl=2", "discretization.grading_ctrl = 2"),
    ("discretization.grade_toward='contact_edge'", "discretization.grading_ratio"),  # one ratio, not [u, v]
])
def test_bad_grading_keys_name_the_key(override, key):
    from coupling.scene import SceneError, load_scene

    extra = ["discretization.grading_ratio=[4, 8]"] if "contact_edge" in override else []
    with pytest.raises(SceneError) as err:
        load_scene(SCENE, [override, *extra])
    assert str(err.value).startswith(key)
    assert "\n" not in str(err.value)


def test_the_scene_grading_is_held_on_finer_nets():
    from coupling.model import knot_grading
    from coupling.scene import Scene, load_scene

    s = load_scene(SCENE, ["discretization.ctrl_per_dir=24"])
    (r_u, _), (r_v, _) = knot_grading(Scene.of(s).discretization)
    assert (r_u, r_v) == (pytest.approx(held_ratio(21, 7, 32.0)), pytest.approx(held_ratio(21, 7, 64.0)))
    assert r_u < 32 and r_v < 64
    s = load_scene(SCENE, ["tweezers.contact='rigid'", "discretization.grade_toward='contact_edge'",
                           "discretization.grading_ratio=8"])
    assert knot_grading(Scene.of(s).discretization, D) == contact_grading(D, 8.0)


def test_a_rigid_run_reports_the_bead_and_its_reaction(tmp_path):
    import json

    out = subprocess.run([sys.executable, "-m", "coupling.run", str(SCENE), "--set", "tweezers.contact='rigid'",
                          "--set", "discretization.grade_toward='contact_edge'", "--set",
                          "discretization.grading_ratio=8", "--set", "discretization.ctrl_per_dir=11", "--set",
                          "tweezers.steps=2", "--set", "tweezers.force_pN=50", "--set",
                          "output.surface_samples_per_element=0", "--out", str(tmp_path), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    results = json.loads((tmp_path / "results.json").read_text())
    for step in results["steps"]:
        # the tip lies in the contact region: the axial diameter is twice the rim radius plus the bead's travel
        assert step["axial_um"] == pytest.approx(2 * (3.91 + step["bead_displacement_um"]), abs=1e-9)
        assert step["contact_reaction_pN"] == pytest.approx(step["load"], rel=1e-6)  # the scene's Newton tolerance
    contact = results["contact"]
    assert contact["rigid_control_points"] == len(contact["reaction_xyz_pN"]) == len(contact["reference_xyz_um"])
    assert 4 * sum(r[2] for r in contact["reaction_xyz_pN"]) == pytest.approx(50.0, rel=1e-6)


def test_the_rigid_bead_is_refused_on_the_fem_shell():
    from coupling.scene import SceneError, load_scene

    with pytest.raises(SceneError, match=r"^tweezers\.contact = 'rigid': the glued bead is built on the IGA shell"):
        load_scene(SCENE, ["tweezers.contact='rigid'", "discretization.method='fem'"])
