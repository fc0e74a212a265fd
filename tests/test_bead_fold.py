"""The clamped glued edge's limit point (docs/bead_contact.md section 2f): at p = 3, 40 x 40 the rigid contact's load
path has a fold at 73.324 pN, where a mode of the membrane just beyond the contact edge loses its stiffness (its
eigenvalue falls as sqrt(F_c - F), 0.075 at 73.300 and 0.041 at 73.320 pN) while the tangent stays positive
definite below it; no equilibrium follows it nearby, and the run ends there in one line instead of creeping toward
it for ever."""
import numpy as np
import pytest

from coupling import api
from coupling.errors import RunFailed
from coupling.mechanics import run_tweezers
from coupling.scene import typed

SCENE = api.ROOT / "scenes" / "optical_tweezers.toml"
FOLD_P3_N40 = 73.324  # pN, measured: fine load steps stall at 73.32380, the mode's eigenvalue extrapolates to 73.326


@pytest.mark.slow
def test_the_rigid_contact_at_p3_40x40_stops_at_its_limit_point_in_one_line(tmp_path):
    scene = typed(api.load_scene(SCENE, ["discretization.degree=3", "discretization.ctrl_per_dir=40",
                                         "discretization.grade_toward='contact_knot'", "tweezers.contact='rigid'",
                                         "output.surface_samples_per_element=0"]))
    with pytest.raises(RunFailed, match="limit point near 73") as stop:
        run_tweezers(scene, tmp_path / "run", verbose=False)
    message = str(stop.value)
    assert "\n" not in message and "positive definite" in message and "clamped edge folds" in message
    assert "only come closer to it" in message  # not the advice to take more steps or cuts
    load = float(message.split("last converged load ")[1].split()[0])
    # stalled within the increment floor below the fold (12.5 pN / 2^8 = 0.049 pN), never beyond it
    assert FOLD_P3_N40 - 4 * 12.5 / 2 ** 8 < load < FOLD_P3_N40
    assert np.isclose(load, float(message.split("limit point near ")[1].split()[0]), rtol=1e-5)
