"""A gmsh mesh built ahead, in a child process of rank 0, while rank 0 builds the one it needs now (the FEM field's
meshing).

Where a voltage step starts on a new gmsh mesh, the step's spring probe (coupling.stabilisation) moves it next by
1e-3 um, and where that move breaks the new mesh (the 1.5 V step of the default run: a sliver at the membrane
inverts, docs/field_reuse.md) the probe needs a second gmsh mesh, made on the probed net. A child process builds that
one while rank 0 builds the first; the probe takes it if it is needed. Whether it is is known as soon as rank 0's own
mesh exists (the probe's move is a function of that mesh), so rank 0 then ends the child at once where the probe will
not need it: before, rank 1 built it and every rank waited for it in the next collective, 2-3.5 s of the 1.625 V
step, whose probe mesh gmsh untangles and whose probe never needed it (docs/coupled_floor.md, fourth session).

gmsh is deterministic where it does not untangle, so the mesh is the one rank 0 would have made
(tests/test_mesh_ahead.py); where it untangles, its optimiser does not repeat itself from one process to the next,
however alike (the 1.5 V probe's net: two fresh children 1.06e-8 um apart, a child and rank 0 8.4e-9 um), as on
rank 1 before and in every run of main: default runs end up to 2.6e-12 apart (relative) on the same path
(docs/coupled_floor.md, fourth session). Each child builds one mesh; the next is started at once, at the lowest
priority, and waits with its imports done.

`python -m coupling.fields.ahead` is the child: one pickled request (membrane, surface, mesh arguments) on stdin, the
pickled build_mesh outcome on stdout, with what rank 0 would compute next from the mesh: its membrane nodes, their
(u, v) and the anchors of the shell's quadrature points (0.4-0.5 s of rank 0's at load 5), the same bits.
"""
from __future__ import annotations

import copy
import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from shell_iga.assembly import any_core

MESH_RETRY_FACTORS = (1.0, 0.8, 0.64)


def build_mesh(membrane, surface, mesh_args: dict):
    """(mesh, None, membrane size) or (None, error, None) by gmsh in this process; when curving a size-h mesh onto a
    tightly bent membrane fails (gmsh's high-order untangling can give up), retry finer, which resolves the
    curvature: h, 0.8 h, 0.64 h."""
    error = None
    for factor in MESH_RETRY_FACTORS:
        args = dict(mesh_args, membrane_size=mesh_args["membrane_size"] * factor)
        try:
            return membrane.build(surface, **args), None, args["membrane_size"]
        except ValueError as err:  # MeshQualityError included: the run must not wait for a mesh
            error = str(err)
    return None, error, None


def ahead_outcome(membrane, surface, mesh_args: dict):
    """build_mesh's outcome and the mesh placed on the membrane: (membrane nodes, their parameters, the quadrature
    points' anchors), as coupling.fields.fem.FieldSolver places a mesh it built (None where none was built)."""
    from meshes.moving import membrane_nodes

    mesh, error, size = build_mesh(membrane, surface, mesh_args)
    if mesh is None:
        return mesh, error, size, None
    nodes = membrane_nodes(mesh)
    uv = membrane.parameters(surface, mesh, nodes)
    return mesh, error, size, (nodes, uv, membrane.quadrature_anchors(mesh, nodes, uv))


class MeshAhead:
    """At most one mesh at a time built ahead in a child process; rank 0's (a run on one rank builds none: its
    second core, if any, is not the run's).

    start(membrane, surface, mesh_args) hands the child a mesh to build; take(net) returns its outcome if it was that
    net's (build_mesh's and the placed nodes: ahead_outcome), else None; drop() ends the child's build (the outcome
    is not wanted)."""

    def __init__(self, active: bool):
        self.active = active
        self.net = None  # the net the child is meshing (its outcome not yet read)
        self.child = None  # the child process: building self.net, or waiting for a request (it ends with rank 0)
        self.request = None  # the thread writing the request (the child may still be importing: no wait for it)

    def _spawn(self):
        """The next child, started now so that its imports (0.9 s CPU) are done when it is asked; at the lowest
        priority, so that it takes only a core the ranks leave (an unniced child started after a take or a drop
        imported during the field solves that followed: the 1.625 V step's mesh_s 2.1-4.5 s against main's
        1.0-2.4 s at load 5-10). This package's own copy, whatever the working directory and the installed one."""
        if self.child is None:
            path = os.pathsep.join([str(Path(__file__).resolve().parents[2]), os.environ.get("PYTHONPATH", "")])
            self.child = subprocess.Popen([sys.executable, "-m", "coupling.fields.ahead"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": path})

    def start(self, membrane, surface, mesh_args: dict) -> bool:
        """Mesh surface in the child (rank 0); whether a mesh is built ahead."""
        if not self.active:
            return False
        self.drop()  # one at a time
        self._spawn()  # the first one (a run that never meshes ahead, as a field-only one, starts none)
        light = copy.copy(membrane)
        light.quad = SimpleNamespace(uv=getattr(membrane.quad, "uv", None))  # the anchors need (u, v), not bases
        request = pickle.dumps((light, surface, mesh_args))
        stdin = self.child.stdin

        def write():
            # a write to a child already ended raises SIGPIPE in this thread, and PETSc's handler of it aborts the
            # process (seen: a drop while the child still imported): blocked here, the write fails with EPIPE
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGPIPE})
            try:
                stdin.write(request)
                stdin.close()
            except OSError:  # the child has died (or was ended): take() finds no outcome, rank 0 builds its own
                pass

        self.request = threading.Thread(target=write, daemon=True)
        self.request.start()
        self.net = np.array(membrane.control_points(surface))
        return True

    def take(self, net):
        """The child's build_mesh outcome for net if it was built ahead, else None (another net's build goes on)."""
        if self.net is None or not np.array_equal(self.net, net):
            return None
        try:
            outcome = pickle.load(self.child.stdout)
        except (EOFError, pickle.UnpicklingError, OSError):
            outcome = None  # the child failed: rank 0 builds it itself
        self._end()
        return outcome

    def drop(self):
        """End a build not taken (rank 0)."""
        if self.net is not None:
            self.child.kill()
            self._end()

    def _end(self):
        self.child.wait()
        self.request.join()
        self.child.stdout.close()
        self.child, self.net = None, None
        self._spawn()


def _child():
    # a Ctrl-C reaches the whole process group: the run records its stop; this build is not wanted any more
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    os.nice(19)  # see MeshAhead._spawn
    any_core()  # it inherited rank 0's core: the 1.5 V step 7.0-7.8 s on it, 4.3-5.2 s unbound (idle, 2 runs each)
    out = os.fdopen(os.dup(1), "wb")  # the outcome's pipe; anything a library prints goes to stderr instead
    os.dup2(2, 1)
    import coupling.fields.membranes  # noqa: F401  (gmsh and the NURBS, imported before the request comes)

    try:
        membrane, surface, mesh_args = pickle.load(sys.stdin.buffer)
    except EOFError:  # rank 0 ended (or never needed this child)
        return
    outcome = ahead_outcome(membrane, surface, mesh_args)
    try:
        pickle.dump(outcome, out)
        out.close()
    except BrokenPipeError:  # rank 0 ended or dropped the build meanwhile: nobody wants it
        pass


if __name__ == "__main__":
    _child()
