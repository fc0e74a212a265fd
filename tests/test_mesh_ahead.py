"""A gmsh mesh built ahead in rank 0's child process (coupling.fields.ahead) is the mesh rank 0 would have built: the
field solves on it, and so a coupled run, are the same bit for bit; one the probe will not need is ended as soon as
the step's own mesh shows it."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import child_env

SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    from mpi4py import MPI
    from coupling.api import load_scene
    from coupling.fields.fem import FieldSolver
    from coupling.model import membrane_patch
    from shell_iga.quadrature import gauss_quadrature

    comm = MPI.COMM_WORLD
    scene = load_scene("scenes/sphere_field.toml", ["field_mesh.membrane_size_um=0.8", "field_mesh.motion='move'"])
    surface, _ = membrane_patch(scene)
    load = scene["electric"]["field_V_per_m"]
    # the second net is the first inflated by 80 %: the first mesh moved onto it stretches its membrane edges by 1.8,
    # beyond even a probe's limit remesh_stretch ** 2 = 1.69, so the probe needs a new gmsh mesh
    inflated = surface.with_control_points(1.8 * surface.control_points)
    results = {}
    for ahead in (False, True):
        solver = FieldSolver(scene, gauss_quadrature(surface), comm)
        first = solver.solve(surface, load, step_start=True, ahead=inflated if ahead and comm.rank == 0 else None)
        probe = solver.solve(inflated, load, step_start=False, same_mesh=True)
        # rank 0's: the probe's mesh, its membrane nodes' (u, v) and the quadrature's anchors (the child's, ahead)
        mesh = (solver.mover.mesh, solver.uv, solver.anchors[None]) if comm.rank == 0 else None
        results[ahead] = (first.traction, probe.traction, mesh, dict(solver.counts))
    # a probe that the new mesh survives (1e-3 um): the child's mesh is dropped at once, before the probe, and the
    # next one built ahead is taken
    solver = FieldSolver(scene, gauss_quadrature(surface), comm)
    nudged = surface.with_control_points(surface.control_points + 1e-3)
    pending = []  # after each step start: whether a mesh ahead is still being built for the probe
    for _ in range(2):
        solver.mover = None  # a new gmsh mesh at each step start, as after a stretch
        solver.solve(surface, load, step_start=True, ahead=(nudged if comm.rank == 0 else None))
        pending.append(solver.ahead.net is not None)
        solver.solve(nudged, load, step_start=False, same_mesh=True)
    solver.mover = None
    solver.solve(surface, load, step_start=True, ahead=(inflated if comm.rank == 0 else None))
    pending.append(solver.ahead.net is not None)
    solver.solve(inflated, load, step_start=False, same_mesh=True)
    dropped = [solver.counts[k] for k in ("gmsh_meshes", "ahead_meshes", "ahead_taken")]
    if comm.rank == 0:
        (t1, p1, (m1, uv1, a1), c1), (t2, p2, (m2, uv2, a2), c2) = results[False], results[True]
        anchors = [np.array_equal(x, y) for side1, side2 in zip(a1, a2) for x, y in zip(side1, side2)]
        np.savez(sys.argv[1], same=[np.array_equal(t1, t2), np.array_equal(p1, p2),
                                    np.array_equal(m1.points, m2.points), np.array_equal(m1.cells, m2.cells),
                                    np.array_equal(m1.facets, m2.facets), np.array_equal(m1.cell_tags, m2.cell_tags),
                                    np.array_equal(uv1, uv2), len(anchors) == 4 and all(anchors)],
                 gmsh=[c1["gmsh_meshes"], c2["gmsh_meshes"]], ahead=[c2["ahead_meshes"], c2["ahead_taken"]],
                 dropped=dropped, pending=pending)
""")


@pytest.mark.mpi
def test_a_mesh_built_ahead_in_a_child_is_the_one_rank_0_builds(tmp_path):
    script = tmp_path / "ahead.py"
    script.write_text(SCRIPT)
    out = tmp_path / "ahead.npz"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # one PT-SCOTCH thread, as coupling.run sets: else the partition, and so the Krylov round-off, varies per call
    env = child_env(SCOTCH_PTHREAD_NUMBER="1", OPENBLAS_NUM_THREADS="1")
    process = subprocess.run(["mpirun", "-n", "2", sys.executable, str(script), str(out)], env=env,
                             cwd=root, timeout=600, capture_output=True, text=True)
    assert process.returncode == 0, process.stderr[-3000:]
    result = np.load(out)
    assert list(result["gmsh"]) == [2, 2]  # the probe's surface needed its own gmsh mesh in both
    assert list(result["ahead"]) == [1, 1]  # built by the child while rank 0 made the first, and taken
    # the same mesh, parameters and anchors, so the same field, bit for bit
    assert result["same"].all(), result["same"]
    # three step starts meshed ahead: the two probes that moved their mesh dropped rank 1's, the third took it
    assert list(result["dropped"]) == [4, 3, 1]
    # the nudged probes' meshes ended with the step's own mesh, the inflated probe's kept for it
    assert list(result["pending"]) == [False, False, True]


DROP_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    from coupling.api import load_scene
    from coupling.fields.ahead import MeshAhead
    from coupling.fields.fem import FieldSolver  # PETSc, with its signal handlers
    from coupling.model import membrane_patch
    from shell_iga.quadrature import gauss_quadrature

    # the cell's 7056 quadrature points: their (u, v) in the request (113 KB) are more than a pipe holds
    scene = load_scene("scenes/electrodeformation.toml", ["field_mesh.membrane_size_um=0.8"])
    surface, _ = membrane_patch(scene)
    solver = FieldSolver(scene, gauss_quadrature(surface))
    assert len(solver.membrane.quad.uv) == 7056
    ahead = MeshAhead(active=True)
    net = solver._rounded(surface)
    for _ in range(3):  # dropped while the child still imports, before it has read its request
        ahead.start(solver.membrane, net, solver.mesh_args)
        ahead.drop()
    ahead.start(solver.membrane, net, solver.mesh_args)
    mesh, error, size, (nodes, uv, anchors) = ahead.take(solver.membrane.control_points(net))
    own = solver._build(net)[0]
    print(np.array_equal(mesh.points, own.points) and np.array_equal(mesh.cells, own.cells))
""")


def test_a_mesh_ahead_dropped_at_once_ends_quietly(tmp_path):
    # a drop can come while the child still imports: rank 0's write of the request then meets a closed pipe, whose
    # SIGPIPE PETSc's handler turned into an abort of the run (seen); the next mesh ahead is still taken, and equal
    script = tmp_path / "drop.py"
    script.write_text(DROP_SCRIPT)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    done = subprocess.run([sys.executable, str(script)], env=child_env(OPENBLAS_NUM_THREADS="1"), cwd=root,
                          timeout=300, capture_output=True, text=True)
    assert done.returncode == 0 and "PETSC ERROR" not in done.stderr, done.stderr[-3000:]
    assert done.stdout.split() == ["True"]
