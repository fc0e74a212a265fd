"""The coupled run's converged state checked against a field computed apart from the run (issue 21, item 6).

At the exact coupled equilibrium a* the map of Algorithm 1 (field on a, then the shell's equilibrium under its loads,
from a) leaves a* where it is. The run stops at g = G(x_j) once |G(x_j) - x_j| < tol |x_j| (the control net's
relative change), so one more application of G from g, with the field solved by a fresh solver (its own mesh import,
forms, matrix, GAMG, a zero start: none of the moved-mesh reuse, warm start or preconditioner reuse of the run), must
move the net by less than tol, and by less than the run's last change wherever G contracts. The field mesh is the
run's own (rebuilt from the control net it was made on and moved onto g, as a resumed run does): the check is on the
fixed point, not on the field's discretisation. A gmsh mesh made afresh on g gives tractions of another
discretisation: measured here F_z 153.31 pN against 152.73 (3.9e-3) and a change of G of 1.9e-3, the field mesh's
error at 0.8 um, not the fixed point's.

The IGA coupled test (tests/test_field_iga.py) checks the residual under a fresh IGA field for IQN-ILS only.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
# 4 steps to 2 V on a coarse shell and field; one rank (about 17 s a run on an idle machine)
COARSE_2V = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
             "--set", "electric.steps=4", "--set", "field_mesh.membrane_size_um=0.8",
             "--set", "field_mesh.max_size_um=5.0", "--quiet"]


@pytest.mark.parametrize("acceleration", ["iqn-ils", "aitken"])
def test_converged_state_is_a_fixed_point_of_a_fresh_field(tmp_path, acceleration):
    # measured (tol 1e-3): IQN-ILS last change 2.2e-4, fresh map's change 3.8e-5; Aitken 8.5e-4 and 1.3e-4. On this
    # scene the plain iteration contracts monotonically, so Aitken's omega stays clipped at 1: its run is the plain
    # Algorithm 1's ("none" ends on the same digits).
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(ROOT / "scenes" / "electrodeformation.toml"),
                          *COARSE_2V, "--set", f"coupling.acceleration='{acceleration}'", "--out", str(tmp_path)],
                         capture_output=True, text=True, cwd=ROOT, env=child_env(OPENBLAS_NUM_THREADS="1"),
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    from mpi4py import MPI

    from coupling.scheme import FIELD_MESH_BASE, CoupledRun
    from coupling.state import saved_array
    from shell_iga.newton import solve_equilibrium

    results = json.loads((tmp_path / "results.json").read_text())
    assert results["scene"]["coupling"]["acceleration"] == acceleration
    last = results["steps"][-1]
    assert last["load"] == 2.0 and last["fixed_point_criterion"] == "control_net"
    tol = results["scene"]["coupling"]["tolerance"]
    with np.load(tmp_path / "state.npz") as state:
        g = np.array(state["a"])
    run = CoupledRun(results["scene"], MPI.COMM_SELF)
    run.field.restore_base(run.surface, saved_array(tmp_path, FIELD_MESH_BASE))
    field = run.field.solve(run.model.current_surface(g), 2.0, step_start=False)
    assert run.field.counts["gmsh_meshes"] == 0 and run.field.counts["pc_setups"] == 1  # the run's mesh, fresh GAMG
    shell = run.model.with_load_pattern(run.shell_loads(g, field))
    image, info = solve_equilibrium(shell, g, 1.0, run.options)
    assert info.converged
    x = run.model.current_control_points(g)
    change = np.linalg.norm(run.model.current_control_points(image) - x) / np.linalg.norm(x)
    assert change < tol
    assert change < last["fixed_point_changes"][-1]
