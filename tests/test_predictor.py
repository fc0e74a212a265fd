"""The voltage-step predictor of the coupled run: the secant in V^2 through the last two converged states, its step
no longer than the last one, and no prediction outside the WLC domain."""
from types import SimpleNamespace

import numpy as np

from coupling.scheme import CoupledRun

B = np.array([0.3, -0.1, 0.2])


def run_with(previous, feasible=lambda a: True):
    return SimpleNamespace(previous=previous, model=SimpleNamespace(feasible=feasible))


def test_a_state_linear_in_v_squared_is_predicted_exactly():
    # a(V) = V^2 b, the small-load response to loads that scale with V^2; step 2 -> 2.5 V is shorter than 1 -> 2 V
    run = run_with((1.0, 1.0 * B))
    assert np.allclose(CoupledRun.predict(run, 2.0, 4.0 * B, 2.5), 6.25 * B, rtol=1e-14)


def test_the_predicted_step_is_at_most_the_last_one():
    # from rest the secant would be 3x the first step (0 -> 0.5 -> 1 V): it is capped at the last step
    run = run_with((0.0, 0.0 * B))
    assert np.allclose(CoupledRun.predict(run, 0.5, 0.25 * B, 1.0), 0.5 * B)


def test_no_prediction_without_two_states_or_outside_the_domain():
    a = 4.0 * B
    assert CoupledRun.predict(run_with(None), 2.0, a, 2.5) is a
    assert CoupledRun.predict(run_with((2.0, B)), 2.0, a, 2.5) is a  # a substep from the same voltage
    assert CoupledRun.predict(run_with((1.0, B), feasible=lambda x: False), 2.0, a, 2.5) is a
