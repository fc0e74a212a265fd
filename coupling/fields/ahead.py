"""A gmsh mesh built ahead on rank 1 while rank 0 builds the one it needs now (the FEM field's meshing).

Rank 0 meshes alone and the other ranks wait (the shell and the mesh live on rank 0). Where a voltage step starts on
a new gmsh mesh, the step's spring probe (coupling.stabilisation) moves it next by 1e-3 um, and where that move
breaks the new mesh (the 1.5 V step of the default run: a sliver at the membrane inverts, docs/field_reuse.md) the
probe needs a second gmsh mesh, made on the probed net. Rank 1 builds that one while rank 0 builds the first; the
probe takes it if it is needed, else it is dropped. gmsh is deterministic, so the mesh is the one rank 0 would have
made (tests/test_mesh_ahead.py): the run is unchanged, bit for bit. Measured on the default run (docs/coupled_floor.md):
the 1.5 V step's second mesh, 2.4 s of gmsh and its high-order optimiser on rank 0, costs its receipt instead.
"""
from __future__ import annotations

import numpy as np

TAG = 2121  # the message tag of a mesh sent ahead


class MeshAhead:
    """One mesh at a time built ahead on rank 1; build(net) -> any picklable result (the caller's gmsh outcome).

    start(net) is collective (rank 0 says which net, or None); take(net) and drop() are rank 0's, and drop() is
    collective too: every result sent is received, so no send is pending when the run ends."""

    def __init__(self, comm, build):
        self.comm, self.build = comm, build
        self.net = None  # rank 0: the net rank 1 is meshing (its result still to be received)
        self.request = None  # rank 1: the send of its last result

    @property
    def active(self) -> bool:
        return self.comm.size > 1

    def start(self, net, surface) -> bool:
        """Collective: rank 0's net (array) or None; rank 1 meshes surface's structure with that net's points.
        Whether a mesh is built ahead."""
        if not self.active:
            return False
        net = self.comm.bcast(None if net is None or self.comm.rank != 0 else np.asarray(net))
        if net is None:
            return False
        self.drop()  # one at a time
        if self.comm.rank == 0:
            self.net = net
        elif self.comm.rank == 1:
            self.request = self.comm.isend(self.build(net, surface), dest=0, tag=TAG)
        return True

    def take(self, net):
        """Rank 0: rank 1's result for net if it was built ahead, else None (another net's result stays)."""
        if self.net is None or not np.array_equal(self.net, net):
            return None
        self.net = None
        return self.comm.recv(source=1, tag=TAG)

    def drop(self):
        """Collective: receive and forget a result rank 0 did not take; rank 1's send completes."""
        if not self.active:
            return
        if self.comm.rank == 0 and self.net is not None:
            self.comm.recv(source=1, tag=TAG)
            self.net = None
        if self.request is not None:
            self.request.wait()
            self.request = None
