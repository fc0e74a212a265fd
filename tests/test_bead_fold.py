"""The clamped glued edge's limit point (docs/bead_contact.md section 2f): at p = 3, 40 x 40 the rigid contact's load
path has a fold at 73.324 pN, where a mode of the membrane just beyond the contact edge loses its stiffness (its
eigenvalue falls as sqrt(F_c - F), 0.075 at 73.300 and 0.041 at 73.320 pN) while the tangent stays positive
definite below it; no equilibrium follows it nearby. solver.limit_points = 'jump' (the default) passes it as the
load-controlled system does, by the energy's minimiser at the next target (the far branch); 'stop' ends the run
there in one line instead of creeping toward it for ever."""
import numpy as np
import pytest

from coupling import api
from coupling.errors import RunFailed
from coupling import mechanics
from coupling.mechanics import run_tweezers
from coupling.scene import SceneError, typed
from shell_iga.newton import LoadStepError

SCENE = api.ROOT / "scenes" / "optical_tweezers.toml"
FOLD_P3_N40 = 73.324  # pN, measured: fine load steps stall at 73.32380, the mode's eigenvalue extrapolates to 73.326
AXIAL_P3_N40 = 14.807784674  # um at 200 pN past the fold (in process: 14.807784674137)
RIGID = ["discretization.degree=3", "discretization.grade_toward='contact_knot'", "tweezers.contact='rigid'",
         "output.surface_samples_per_element=0"]


def test_limit_points_takes_jump_or_stop_and_refuses_the_rest_in_one_line():
    assert typed(api.load_scene(SCENE, [])).solver.limit_points == "jump"
    with pytest.raises(SceneError, match=r"^solver\.limit_points = 'arc-length': must be one of jump, stop$"):
        typed(api.load_scene(SCENE, ["solver.limit_points='arc-length'"]))


def test_a_stall_named_a_limit_point_is_passed_by_the_minimiser_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    # the driver's bookkeeping, with a stall injected on a small net (p = 3, 13 x 10): the load path converges at
    # 12.5, 25 and 37.5 pN and then "stalls" toward 50 pN from its positive-definite state, which limit_point names a
    # limit point; the minimiser's 12.5-pN jump lands on the branch load control follows, and the run goes on to
    # 200 pN there
    scene = typed(api.load_scene(SCENE, RIGID + ["discretization.ctrl_per_dir=10"]))
    plain = run_tweezers(scene, tmp_path / "plain", verbose=False)
    follow, calls = mechanics.follow_load_path, []

    def stalling(model, a0, loads, **kwargs):
        calls.append(np.array(loads))
        if len(calls) > 1:
            return follow(model, a0, loads, **kwargs)
        load, a, _ = follow(model, a0, loads[:3], **kwargs)[-1]
        raise LoadStepError(f"load step to {loads[3]:g} stalled", load, a, stalled=True)

    monkeypatch.setattr(mechanics, "follow_load_path", stalling)
    output = run_tweezers(scene, tmp_path / "jump")
    (line,) = [line for line in capsys.readouterr().out.splitlines() if "energy minimiser" in line]
    assert line.startswith("[tweezers]   limit point near 37.5 pN: the energy minimiser at 50 pN jumps")
    (jump,) = output.results["snap_throughs"]
    assert (jump["from_pN"], jump["to_pN"]) == (37.5, 50.0) and jump["iterations"] > 0 and jump["energy_drop_pN_um"] > 0
    assert set(jump) >= {"edge_min_area_ratio_before", "edge_min_area_ratio_after", "wall_s"}
    assert len(calls) == 2 and np.array_equal(calls[1], np.linspace(62.5, 200.0, 12))
    assert [step["load"] for step in output.steps] == [step["load"] for step in plain.steps]
    assert output.results["remaining_steps"] == 0 and "stopped" not in output.results
    assert abs(output.steps[-1]["axial_um"] - plain.steps[-1]["axial_um"]) < 1e-7


@pytest.mark.slow
def test_the_rigid_contact_at_p3_40x40_jumps_at_its_limit_point_onto_the_far_branch(tmp_path):
    scene = typed(api.load_scene(SCENE, RIGID + ["discretization.ctrl_per_dir=40"]))
    output = run_tweezers(scene, tmp_path / "run", verbose=False)
    (jump,) = output.results["snap_throughs"]
    assert FOLD_P3_N40 - 4 * 12.5 / 2 ** 8 < jump["from_pN"] < FOLD_P3_N40 and jump["to_pN"] == 75.0
    # the edge zone beyond the clamped edge collapses: a/A 0.71 -> 0.25 (N = 28's snap: 0.71 -> 0.35)
    assert jump["edge_min_area_ratio_before"] > 0.7 > 0.3 > jump["edge_min_area_ratio_after"]
    assert len(output.steps) == 16 and abs(output.steps[-1]["axial_um"] - AXIAL_P3_N40) < 1e-7


@pytest.mark.slow
def test_the_rigid_contact_at_p3_40x40_stops_at_its_limit_point_in_one_line(tmp_path):
    scene = typed(api.load_scene(SCENE, RIGID + ["discretization.ctrl_per_dir=40", "solver.limit_points='stop'"]))
    with pytest.raises(RunFailed, match="limit point near 73") as stop:
        run_tweezers(scene, tmp_path / "run", verbose=False)
    message = str(stop.value)
    assert "\n" not in message and "positive definite" in message and "clamped edge folds" in message
    assert "only come closer to it" in message  # not the advice to take more steps or cuts
    load = float(message.split("last converged load ")[1].split()[0])
    # stalled within the increment floor below the fold (12.5 pN / 2^8 = 0.049 pN), never beyond it
    assert FOLD_P3_N40 - 4 * 12.5 / 2 ** 8 < load < FOLD_P3_N40
    assert np.isclose(load, float(message.split("limit point near ")[1].split()[0]), rtol=1e-5)


def test_a_run_stopped_at_a_limit_point_resumes_with_the_jump(tmp_path, monkeypatch):
    # 'stop' names the way on (a resume with 'jump', a key a resume may change), and the resumed run ends where an
    # uninterrupted one does: the converged steps before the stop are not the key's business
    from coupling.run import main

    scene = typed(api.load_scene(SCENE, RIGID + ["discretization.ctrl_per_dir=10"]))
    plain = run_tweezers(scene, tmp_path / "plain", verbose=False)
    follow = mechanics.follow_load_path

    def stalling(model, a0, loads, **kwargs):
        load, a, _ = follow(model, a0, loads[:3], **kwargs)[-1]
        raise LoadStepError(f"load step to {loads[3]:g} stalled", load, a, stalled=True)

    monkeypatch.setattr(mechanics, "follow_load_path", stalling)
    stopped = typed(api.load_scene(SCENE, RIGID + ["discretization.ctrl_per_dir=10", "solver.limit_points='stop'"]))
    with pytest.raises(RunFailed, match="limit point near 37.5") as stop:
        run_tweezers(stopped, tmp_path / "stopped", verbose=False)
    assert f"--resume {tmp_path / 'stopped'} --set solver.limit_points=jump" in str(stop.value)
    monkeypatch.undo()
    assert main(["--resume", str(tmp_path / "stopped"), "--set", "solver.limit_points=jump", "--quiet"]) == 0
    resumed = api.Results.load(tmp_path / "stopped")
    assert [s["load"] for s in resumed.steps] == [s["load"] for s in plain.steps]
    assert abs(resumed.steps[-1]["axial_um"] - plain.steps[-1]["axial_um"]) < 1e-9


def test_the_fold_benchmark_follows_a_stable_path_on_the_coarsest_net(capsys):
    """benchmarks.bead_fold on 7 x 7 at p = 2 (no fold below 200 pN): at every target a positive-definite tangent
    (banded Cholesky, lowest eigenvalue > 0) and a bead that moves further along the pull as the force grows."""
    import re

    from benchmarks.bead_fold import main

    assert main(["2", "7", "--start", "25", "--steps", "12.5", "--to", "50"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("F ")]
    loads = [float(re.search(r"^F\s+([\d.]+) pN", line)[1]) for line in lines]
    assert loads == [12.5, 25.0, 37.5, 50.0]
    assert all(" cholesky " in line for line in lines)
    lowest = [float(re.search(r"eigenvalues \[\s*([-\d.e+]+)", line)[1]) for line in lines]
    assert min(lowest) > 0.0
    w = [float(re.search(r" w ([-\d.]+) um", line)[1]) for line in lines]
    assert np.all(np.diff([0.0] + w) > 0.0)
