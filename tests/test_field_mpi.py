"""The membrane loads do not depend on the number of ranks: the same solve under `mpirun -n 2` and in one process."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import child_env

SCRIPT = textwrap.dedent("""
    import sys, types
    import numpy as np
    from mpi4py import MPI
    sys.path.insert(0, {tests!r})
    from test_field_sphere import BOX, NORMALS, POINTS, SPHERE, TABLE3, sphere_patch
    from field_fem import potential, traction
    from meshes.domain import build_octant_domain

    comm = MPI.COMM_WORLD
    if comm.rank == 0:  # gmsh runs on one rank; the others pass empty arrays
        data = build_octant_domain(sphere_patch(SPHERE.radius), BOX, membrane_size=1.0, growth=0.3, max_size=1.0,
                                   order=2)
    else:
        data = types.SimpleNamespace(points=np.zeros((0, 3)), cells=np.zeros((0, 10), int), cell_tags=np.zeros(0),
                                     facets=np.zeros((0, 6), int), facet_tags=np.zeros(0))
    solution = potential.solve_potential(potential.import_mesh(data, comm), TABLE3, degree=2, solver="gamg",
                                         dirichlet=SPHERE.box_dirichlet())
    # every rank passes its own copy of the points: rank 0's are used, the others may differ
    mine = (POINTS, NORMALS) if comm.rank == 0 else (None, None)
    loads = traction.membrane_traction(solution, *mine)
    everyone = comm.allgather(loads["traction"])
    assert all(np.array_equal(everyone[0], t) for t in everyone), "ranks disagree"
    if comm.rank == 0:
        np.savez(sys.argv[1], traction=loads["traction"], jump=loads["jump"], size=comm.size)
""")


def run(tmp_path, n_ranks):
    script = tmp_path / "loads.py"
    script.write_text(SCRIPT.format(tests=os.path.dirname(__file__)))
    out = tmp_path / f"loads_{n_ranks}.npz"
    env = child_env()
    command = [sys.executable, str(script), str(out)]
    if n_ranks > 1:
        command = ["mpirun", "-n", str(n_ranks)] + command
    process = subprocess.run(command, env=env, cwd=tmp_path, timeout=600, capture_output=True, text=True)
    assert process.returncode == 0, process.stderr[-3000:]
    result = np.load(out)
    assert result["size"] == n_ranks
    return result


@pytest.mark.mpi
def test_two_ranks_and_one_agree_on_membrane_loads(tmp_path):
    serial, parallel = run(tmp_path, 1), run(tmp_path, 2)
    for key in ("traction", "jump"):
        difference = np.linalg.norm(parallel[key] - serial[key])
        print(f"{key}: |parallel - serial| / |serial| = {difference / np.linalg.norm(serial[key]):.2e}")
        assert difference < 1e-6 * np.linalg.norm(serial[key]), key
