"""The hinged rigid contact (tweezers.contact = 'hinged'): the bead-axis patch with its contact edge a C0 knot line
(shell_iga.bead_patch, hinged=True). The cap moves rigidly with the bead, exactly its rows are glued (the edge row
among them) and nothing beyond, the membrane keeps its position at the edge but not its slope (a kink is allowed),
the bead carries F, the reduced residual and tangent are the energy's derivatives."""
from pathlib import Path

import numpy as np
import pytest

from shell_iga.assembly import TERMS
from shell_iga.bead import bead_axis_bead_model, edge_measures
from shell_iga.bead_patch import bead_axis_knots, bead_axis_octant
from shell_iga.constitutive import PARAMETER_SETS
from shell_iga.newton import NewtonOptions, follow_load_path

SET1 = PARAMETER_SETS["set1"]
D = 1.1
P, N_CAP = 3, 2
SCENE = Path(__file__).resolve().parent.parent / "scenes" / "optical_tweezers.toml"
OPTIONS = NewtonOptions(residual_rtol=1e-13, increment_rtol=1e-13, residual_atol=1e-11)


@pytest.fixture(scope="module")
def patch():
    surface, u_e, _ = bead_axis_octant(P, 6, 6, D, n_cap=N_CAP, hinged=True)
    return surface, u_e


# the bead model on it and a random state (test_bead_patch's fixtures, resolved against the hinged patch above)
from test_bead_patch import deformed, model  # noqa: E402, F401
from test_bead_patch import displacement_at_the_edge, displacement_beyond_the_edge  # noqa: E402


def test_the_edge_knot_has_multiplicity_p():
    for p in (2, 3, 4):
        clamped, hinged = (bead_axis_knots(p, 8, 8, 0.13, hinged=h)[0] for h in (False, True))
        assert np.count_nonzero(clamped == 0.13) == p - 1 and np.count_nonzero(hinged == 0.13) == p
        assert np.array_equal(np.unique(clamped), np.unique(hinged))  # the same elements


def test_the_cap_moves_rigidly_and_nothing_beyond_it(model, patch, deformed):
    surface, u_e = patch
    rng = np.random.default_rng(4)
    u, v = rng.uniform(0, u_e, 2000), rng.uniform(0, 1, 2000)
    displacement = model.current_surface(deformed).evaluate(u, v) - surface.evaluate(u, v)
    w = model.bead_displacement(deformed)
    assert np.ptp(displacement[:, 2]) < 1e-10 and np.abs(displacement[:, 2] - w).max() < 1e-10
    assert np.abs(displacement[:, :2]).max() < 1e-10
    # the glued set is the cap's rows: the functions non-zero on u < u_e, n_cap + p of them, the last the edge row
    # (the one function non-zero at u = u_e, where the C0 knot makes it interpolate)
    n_v = surface.shape[1]
    assert np.array_equal(model.rigid, np.arange((N_CAP + P) * n_v))
    ctrl, R = surface.basis(np.full(n_v, u_e), np.linspace(0, 1, n_v), nders=0)[:2]
    assert np.all(ctrl[R > 1e-14] // n_v == N_CAP + P - 1)
    # nothing beyond: inside the first outer span the membrane moves on its own
    assert np.ptp(displacement_beyond_the_edge(model, surface, u_e, deformed)[:, 2]) > 1e-4


def test_the_edge_keeps_its_position_but_not_its_slope(model, patch, deformed):
    """C0 across u_e: from outside the displacement is the bead's, its derivative across the edge is not."""
    surface, u_e = patch
    x, xu, xv = displacement_at_the_edge(model, surface, u_e, deformed)
    w = model.bead_displacement(deformed)
    assert np.abs(x - [0.0, 0.0, w]).max() < 1e-10 and np.abs(xv).max() < 1e-9  # along the edge: the bead's
    assert np.abs(xu).max() > 1e-3  # across it: the membrane's own (the clamped edge's is 0, test_bead_patch)


# the reduced model's finite-difference checks of test_model and the bead dof's of test_bead, and the bead's load,
# reaction, rigid cap at equilibrium and Newton's order of test_bead_patch, on the hinged patch (fixtures model,
# deformed, patch here)
from test_model import (test_reduced_residual_is_minus_the_energy_gradient,  # noqa: E402, F401
                        test_reduced_tangent_is_the_residual_derivative, test_reduced_tangent_is_symmetric)
from test_bead import test_the_bead_dof_is_the_work_conjugate_of_its_force  # noqa: E402, F401
from test_bead_patch import (test_the_bead_carries_a_quarter_of_the_force,  # noqa: E402, F401
                             test_the_reaction_equals_the_force_and_the_cap_is_rigid_at_equilibrium)


def test_at_equilibrium_the_membrane_turns_about_the_hinge(model, patch):
    surface, u_e = patch
    (_, a, _), = follow_load_path(model, np.zeros(model.n_dof), [40.0], options=OPTIONS)
    # the hinge is used: the pulled membrane leaves the cap at an angle; the clamped patch's leaves it tangentially
    assert edge_measures(model, a, u_e)["edge_kink_deg"] > 10.0
    clamped_surface, _, _ = bead_axis_octant(P, 6, 6, D, n_cap=N_CAP)
    clamped = bead_axis_bead_model(clamped_surface, SET1, TERMS, u_e)
    (_, b, _), = follow_load_path(clamped, np.zeros(clamped.n_dof), [40.0], options=OPTIONS)
    assert edge_measures(clamped, b, u_e)["edge_kink_deg"] < 1e-4


def test_hinged_needs_the_knot_line_patch_and_builds_its_c0_edge():
    from coupling.model import membrane_patch
    from coupling.scene import SceneError, load_scene

    with pytest.raises(SceneError, match=r"^tweezers\.contact = 'hinged': needs discretization\.grade_toward = "
                                         r"'contact_knot'"):
        load_scene(SCENE, ["tweezers.contact='hinged'"])
    s = load_scene(SCENE, ["tweezers.contact='hinged'", "discretization.grade_toward='contact_knot'",
                           "discretization.ctrl_per_dir=11"])
    from shell_iga.bead_patch import edge_knot

    knots = membrane_patch(s)[0].knots[0]
    assert np.count_nonzero(np.isclose(knots, edge_knot(D), rtol=0, atol=1e-15)) == 3


def test_a_coarse_net_fitted_into_a_finer_one_is_the_same_surface():
    """The levels m = k m_g of the hinged family contain the m_g net's spline space (the breaks phi(i / m) of one
    map, the cap's ceil(m / 8) spans, m equal spans in v): fitted into them (target=), the coarse reference surface
    is reproduced to round-off, so a sequence on one fixed reference geometry separates the mechanics' error from
    the fit's (docs/bead_contact.md section 2d)."""
    coarse = bead_axis_octant(3, 8, 8, D, hinged=True)[0]
    for m in (16, 24):
        fine = bead_axis_octant(3, m, m, D, hinged=True, target=coarse.evaluate)[0]
        u, v = np.random.default_rng(m).uniform(0, 1, (2, 2000))
        assert np.abs(fine.evaluate(u, v) - coarse.evaluate(u, v)).max() < 1e-12


def test_edge_measures_on_a_net_with_no_knot_in_the_edge_strip():
    """7 x 7 at p = 2: the first span beyond the contact edge is wider than the strip; at rest the membrane beside
    the edge keeps its area exactly and has no kink."""
    from coupling import api
    from coupling.mechanics import iga_tweezers_setup
    from coupling.scene import typed
    from shell_iga.bead_patch import edge_knot

    scene = typed(api.load_scene(SCENE, ["discretization.degree=2", "discretization.ctrl_per_dir=7",
                                         "discretization.grade_toward='contact_knot'", "tweezers.contact='rigid'"]))
    model = iga_tweezers_setup(scene)[0]
    u_e = edge_knot(scene.tweezers.contact_diameter_um, scene.geometry.radius_um)
    breaks = np.unique(model.surface.knots[0])
    assert not np.any((breaks > u_e) & (breaks <= u_e + 0.02))  # the case: no break in the strip
    rest = edge_measures(model, np.zeros(model.n_dof), u_e)
    assert abs(rest["edge_min_area_ratio"] - 1.0) < 1e-12 and rest["edge_kink_deg"] < 1e-5
