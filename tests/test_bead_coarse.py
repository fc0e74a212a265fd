"""The coarsest nets of the rigid and hinged contacts (issue 20: every net from 7 control points per direction reaches
200 pN). On the bead-axis patch at 7 control points and p = 2, 3 the edge zone's knots leave the cell to too few
spans (fit 0.055 / 0.040 um against the guard's 0.0391), and coupling.model.membrane_patch fits it on equal outer
spans instead; on the x-polar patch with too few spans the rigid contact is refused in one line."""
import numpy as np
import pytest

from coupling import api
from coupling.mechanics import iga_tweezers_setup
from coupling.model import FIT_TOLERANCE, membrane_patch, newton_options
from coupling.scene import SceneError, typed
from shell_iga.bead_patch import EDGE_ZONE, bead_axis_knots, bead_axis_map, edge_knot
from shell_iga.newton import follow_load_path

SCENE = api.ROOT / "scenes" / "optical_tweezers.toml"
HINGED_CONVERGED = 14.8322422  # um, docs/bead_contact.md section 2d (p = 3, 4 Richardson on 24 to 64 spans)


def seven(p, contact, *extra):
    return typed(api.load_scene(SCENE, [f"discretization.degree={p}", "discretization.ctrl_per_dir=7",
                                        "discretization.grade_toward='contact_knot'", f"tweezers.contact='{contact}'",
                                        *extra]))


@pytest.mark.parametrize("p", [2, 3])
@pytest.mark.parametrize("contact", ["rigid", "hinged"])
def test_seven_control_points_fit_the_cell_within_the_guard_on_equal_outer_spans(p, contact):
    scene = seven(p, contact)
    surface, error = membrane_patch(scene)
    R, D = scene.geometry.radius_um, scene.tweezers.contact_diameter_um
    u_e = edge_knot(D, R)
    equal = bead_axis_knots(p, 7 - p, 7 - p, u_e, zone=None, hinged=contact == "hinged")
    zoned = bead_axis_knots(p, 7 - p, 7 - p, u_e, zone=EDGE_ZONE, hinged=contact == "hinged")
    assert np.array_equal(surface.knots[0], equal[0]) and not np.array_equal(equal[0], zoned[0])
    # the fit error, measured here afresh against the exact cell on a grid of its own (0.023 / 0.012 um)
    g = np.linspace(0.0, 1.0, 241)
    U, V = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    measured = np.linalg.norm(surface.evaluate(U, V) - bead_axis_map(U, V, D, R, u_e=u_e), axis=1).max()
    assert max(measured, error) <= 0.65 * FIT_TOLERANCE * R


def test_a_net_that_the_edge_zone_fits_keeps_its_knots():
    scene = typed(api.load_scene(SCENE, ["discretization.ctrl_per_dir=11", "discretization.grade_toward='contact_knot'",
                                         "tweezers.contact='hinged'"]))
    surface, _ = membrane_patch(scene)
    u_e = edge_knot(scene.tweezers.contact_diameter_um, scene.geometry.radius_um)
    assert np.array_equal(surface.knots[0], bead_axis_knots(3, 8, 8, u_e, hinged=True)[0])


@pytest.mark.parametrize("p, contact", [(2, "rigid"), (3, "rigid"), (2, "hinged"), (3, "hinged"), (5, "hinged")])
def test_seven_control_points_reach_200_pN_and_the_bead_carries_the_force(p, contact):
    scene = seven(p, contact)
    model = iga_tweezers_setup(scene)[0]
    loads = np.linspace(0.0, 200.0, 17)[1:]
    load, a, info = follow_load_path(model, np.zeros(model.n_dof), loads, options=newton_options(scene)[0],
                                     predictor="tangent")[-1]
    assert load == 200.0 and info.converged
    assert np.isclose(4 * model.reaction_resultant(a), 200.0, rtol=1e-9)
    if contact == "hinged":  # measured 14.708, 14.731, 14.813 um at p = 2, 3, 5: within 1 % of the converged value
        assert abs(model.diameters(a).axial - HINGED_CONVERGED) < 0.01 * HINGED_CONVERGED


@pytest.mark.parametrize("p, ratio", [(5, 1), (4, 16)])
def test_the_rigid_contact_on_too_few_spans_of_the_polar_patch_is_refused_in_one_line(p, ratio):
    scene = typed(api.load_scene(SCENE, [f"discretization.degree={p}", "discretization.ctrl_per_dir=7",
                                         f"discretization.grading_ratio={ratio}", "discretization.grading_ctrl=0",
                                         "tweezers.contact='rigid'"]))
    with pytest.raises(SceneError, match="discretization.ctrl_per_dir = 7: .*grade_toward = 'contact_knot'") as err:
        iga_tweezers_setup(scene)
    assert "\n" not in str(err.value)
