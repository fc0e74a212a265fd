"""The FEM field method behind coupling.fields.interface: a gmsh mesh of the domain around the membrane
(moved with it, replaced when it degrades), the dolfinx phasor potential with the admittance jump (eqs. 35-39),
and the Maxwell-stress tractions at the shell's quadrature points (eq. 45), sampled through fixed anchors.
"""
from __future__ import annotations

import logging
import time

import numpy as np
from mpi4py import MPI

from coupling.errors import RunFailed
from coupling.fields.ahead import MeshAhead, build_mesh
from coupling.fields.interface import WARM_STATE, MembraneField, exact_sphere
from coupling.fields.membranes import NurbsMembrane, TriangleMembrane
from coupling.ranks import wait_for_root
from coupling.scene import typed
from field_fem.potential import ElectricalParameters, PotentialSolver, import_mesh, move_mesh
from field_fem.traction import Anchors, membrane_traction
from meshes.moving import MeshMover, membrane_nodes
from meshes.quality import MeshQualityError

def _not_the_compiler(record: logging.LogRecord) -> bool:
    """Drop distutils' INFO lines (`running build_ext`, the gcc command lines: eight a form compiled by the JIT,
    measured on a cold cache), which reach the root logger's stderr handler that importing dolfinx installs."""
    return record.levelno >= logging.WARNING or "distutils" not in record.pathname


logging.getLogger().addFilter(_not_the_compiler)

MESH_INPUT_DECIMALS = 3
MIN_QUALITY = 0.02  # mean ratio below which a moved mesh is broken whatever the step (the mover's own floor)
# The Krylov tolerance of the coupled run's field solves. Measured on the default run (docs/field_reuse.md): at 1e-7
# (warm started, 634-712 GMRES iterations instead of 1053) the 2 V state moved by 1.3e-4, for the fixed point then
# replaced the field mesh at other iterates (6 gmsh meshes instead of 4); at 1e-10 it stays within 3e-7 (the
# reference's rounding).
FIELD_RTOL = 1e-10
# A moved mesh keeps the GAMG hierarchy of an earlier matrix of its step until the residual's decades per iteration
# fall to 1 / 1.5 of those of the solve that built it: 12 set-ups for 56 solves on the default run.
PC_REUSE_GROWTH = 1.5
# A step's first solve on a moved mesh starts from the last potential (scaled by the ratio of the right-hand sides,
# field_fem._dolfinx.LinearSystem.solve) instead of zero; its GAMG is still built for its own matrix. The state.npz
# of a run carries that potential (warm_state), so a resumed run starts where the uninterrupted one did.
WARM_STEP_START = True

def electrical_parameters(scene, voltage: float) -> ElectricalParameters:
    """The scene's (a Scene or its resolved dict) media at this voltage, SI as the scene gives them."""
    e = typed(scene).electric
    return ElectricalParameters(
        sigma_in=e.sigma_in_S_per_m, eps_in=e.eps_in, sigma_out=e.sigma_out_S_per_m, eps_out=e.eps_out,
        membrane_capacitance=e.membrane_C_F_per_m2, membrane_conductance=e.membrane_G_S_per_m2,
        electrode_capacitance=e.electrode_C_F_per_m2, electrode_conductance=e.electrode_G_S_per_m2,
        frequency=e.frequency_Hz, voltage=voltage if e.applied == "electrodes" else 0.0)


class FieldSolver:
    """Mesh + potential + tractions for a given membrane surface; every rank calls `solve` together.

    field_mesh.motion = "remesh" meshes the domain with gmsh for every surface. "move" keeps the last gmsh mesh and
    moves it onto the new surface (meshes.moving): its membrane nodes keep their NURBS parameters, as material
    points of the membrane, and the domain follows by harmonic extension. Whether to call gmsh again is decided
    only on the first surface of a voltage step (`step_start`), a function of the converged state: the worst cell's
    mean ratio or Jacobian ratio below field_mesh.remesh_quality times its value in the gmsh mesh, or a membrane
    edge stretched or shrunk by more than remesh_stretch. Within the step the mesh is only replaced if it breaks
    (inverted or sliver cells, or twice the stretch), so the fixed point iterates on one smooth map.

    Either way the traction is sampled at the shell's quadrature points through their (u, v) (meshes.anchors):
    fixed cells and reference coordinates per gmsh mesh, no search. Under discretization.method = "fem" the
    membrane is the triangle shell's triangulation and the same holds through coupling.fields.membranes.
    """

    def __init__(self, scene, quad, comm=MPI.COMM_WORLD):
        self.scene, self.quad, self.comm = typed(scene), quad, comm
        self.membrane = (TriangleMembrane if self.scene.discretization.method == "fem" else NurbsMembrane)(quad)
        m = self.scene.field_mesh
        self.mesh_args = dict(box=tuple(m.box_um), membrane_size=m.membrane_size_um, growth=m.growth,
                              max_size=m.max_size_um, order=m.geometry_order)
        self.degree = int(m.element[1])
        self.solver = m.solver
        self.motion, self.remesh_quality, self.remesh_stretch = m.motion, m.remesh_quality, m.remesh_stretch
        self.mover, self.uv = None, None  # MeshMover of the last gmsh mesh, parameters of its membrane nodes
        self.base = None  # the (rounded) control net that mesh was made on: with it a resumed run rebuilds it
        self.anchors = {}  # per parameter set (its bytes: the quadrature, output grids): anchors in the last mesh
        self.generation = 0  # gmsh meshes made so far: a new value tells the fixed point its map has changed
        # gmsh and moved meshes on the rank that meshes (of the gmsh meshes, those its child built ahead, and of those
        # the ones taken); GMRES iterations and GAMG set-ups of the field solves
        self.counts = {"gmsh_meshes": 0, "moved_meshes": 0, "ahead_meshes": 0, "ahead_taken": 0,
                       "krylov_iterations": 0, "pc_setups": 0}
        self.solve_split = ("assembly_s", "pc_setup_s", "linear_solve_s")  # the parts of solve_s
        self.potential, self.potential_generation = None, None  # PotentialSolver of the current gmsh mesh
        self.quadrature_anchors = None  # the quadrature points' Anchors in that solver's field mesh
        self.sample_anchors, self.sample_key = None, None  # sample's: the last parameter set's Anchors, its bytes
        self.membrane_sizes = []  # field_mesh.membrane_size_um, or a retry's finer size, of each gmsh mesh made
        self.ahead = MeshAhead(active=comm.size > 1 and comm.rank == 0)
        self.pending_start = None  # restore_warm's (w, b) of this rank, for the mesh restore_base rebuilds

    def warm_state(self) -> dict:
        """The state.npz entries (WARM_STATE) of the last potential, on rank 0 ({} elsewhere, and where the next step
        cannot start from it: no moving mesh, or no solve yet); a collective call."""
        start = (self.potential.start() if self.motion == "move" and self.potential is not None
                 and self.potential_generation == self.generation else None)
        if not self.comm.bcast(start is not None if self.comm.rank == 0 else None) or not WARM_STEP_START:
            return {}
        parts = self.comm.gather(start, root=0)
        if self.comm.rank != 0:
            return {}
        return dict(zip(WARM_STATE, (np.concatenate([w for w, _ in parts]), np.concatenate([b for _, b in parts]),
                                     np.array([len(w) for w, _ in parts]))))

    def restore_warm(self, saved: dict):
        """warm_state's entries (on every rank): this rank's part becomes the last potential of the mesh that
        restore_base rebuilt, if the run had this many ranks (else the resumed step starts from zero)."""
        if not all(k in saved for k in WARM_STATE) or len(saved[WARM_STATE[2]]) != self.comm.size:
            return
        ends = np.cumsum(saved[WARM_STATE[2]])
        part = slice(ends[self.comm.rank] - saved[WARM_STATE[2]][self.comm.rank], ends[self.comm.rank])
        self.pending_start = (saved[WARM_STATE[0]][part], saved[WARM_STATE[1]][part])

    def restore_base(self, surface, control_points):
        """Rebuild the mesh to move from the control net it was made on, so that a resumed run continues as the
        uninterrupted one would have."""
        if self.motion == "move" and control_points is not None:
            self._set_base(self.membrane.with_points(surface, control_points), count=False)

    def _move(self, surface, step_start, same_mesh):
        """The last gmsh mesh moved onto surface, or None where it must be replaced (or there is none)."""
        if (self.motion == "move" or same_mesh) and self.mover is not None:
            q, fresh = self.remesh_quality, self.mover.mesh.stats
            limits = ((q * fresh.min_quality, q * fresh.min_jacobian_ratio, self.remesh_stretch) if step_start
                      else (MIN_QUALITY, 0.0, self.remesh_stretch ** 2))
            try:
                mesh = self.mover.move(self.membrane.targets(surface, self.uv), *limits)
                self.counts["moved_meshes"] += 1
                return mesh
            except MeshQualityError:
                pass  # too distorted or stretched: mesh again
        return None

    def _mesh(self, surface):
        """A new gmsh mesh conforming to surface and None, or None and why none could be made."""
        error = self._set_base(surface)
        if error is not None:
            return None, error
        try:  # onto the exact surface, from the rounded one gmsh meshed
            return self.mover.move(self.membrane.targets(surface, self.uv)), None
        except MeshQualityError:
            # a curved cell that gmsh left nearly flat can invert under even that move (seen once at 2.9 V): the
            # mesh of the rounded net is then the one, 1e-3 um off the membrane at most
            return self.mover.mesh, None

    def _rounded(self, surface):
        """The net gmsh meshes (see _set_base)."""
        m = self.membrane
        return m.with_points(surface, np.round(m.control_points(surface), MESH_INPUT_DECIMALS))

    def _set_base(self, surface, count=True):
        """gmsh on surface rounded to MESH_INPUT_DECIMALS, kept as the mesh to move; the error message if meshing
        failed, else None."""
        # Mesh generation is discontinuous in its input: round-off differences between runs or rank counts (the
        # Krylov solve sums in another order) would otherwise give a different mesh, and so ~1e-4 different
        # tractions. gmsh therefore meshes the net rounded to 1e-3 um, and the mesh is then moved onto the exact
        # surface (by at most that much): two nets that differ by 1e-9 um get one mesh but with a chance of ~1e-6
        # per control point.
        m = self.membrane
        rounded = self._rounded(surface)
        mesh, error, placed = self._gmsh(rounded)
        if mesh is None:
            return error
        self.counts["gmsh_meshes"] += count
        self.generation += 1
        # a mesh built ahead comes with its membrane nodes, their (u, v) and the quadrature's anchors
        nodes, uv, anchors = placed or (membrane_nodes(mesh), None, None)
        self.mover, self.uv = MeshMover(mesh, nodes), m.parameters(rounded, mesh, nodes) if uv is None else uv
        self.base, self.anchors = np.array(m.control_points(rounded)), {} if anchors is None else {None: anchors}
        return None

    def _gmsh(self, surface):
        """gmsh's mesh of surface (or the error) and, where the child built it ahead (coupling.fields.ahead), its
        membrane nodes, their parameters and the quadrature's anchors (else None)."""
        built = self.ahead.take(self.membrane.control_points(surface))
        self.counts["ahead_taken"] += built is not None
        mesh, error, size, placed = (*self._build(surface), None) if built is None else built
        if mesh is not None:
            self.membrane_sizes.append(size)
        return mesh, error, placed

    def _build(self, surface):
        """(mesh, None, membrane size) or (None, error, None) by gmsh on this rank (coupling.fields.ahead)."""
        return build_mesh(self.membrane, surface, self.mesh_args)

    def _survives(self, surface) -> bool:
        """Rank 0: whether the last gmsh mesh moves onto surface within a step (a probe's move, as _move makes it)."""
        try:
            self.mover.move(self.membrane.targets(surface, self.uv), MIN_QUALITY, 0.0, self.remesh_stretch ** 2)
            return True
        except MeshQualityError:
            return False

    def _anchors(self, uv):
        """Per side (corners, barycentric) of the parameter points uv (None: the shell's quadrature points) in the
        current gmsh mesh (rank 0), cached."""
        key = None if uv is None else np.ascontiguousarray(uv, dtype=float).tobytes()
        if key not in self.anchors:
            mesh, nodes = self.mover.mesh, self.mover.membrane
            self.anchors[key] = (self.membrane.quadrature_anchors(mesh, nodes, self.uv) if uv is None
                                 else self.membrane.anchors(mesh, nodes, self.uv, uv))
        return self.anchors[key]

    def sample(self, solution, surface, uv) -> dict:
        """membrane_traction at the surface points of parameters uv (n, 2) (a collective call; rank 0's data). The
        last parameter set's Anchors are kept while the field mesh only moves (the ParaView grid's, sampled at every
        step: 0.03-0.05 s a step at load 3 to find their cells again; the same tractions, tests/test_anchors.py)."""
        points = normals = anchors = key = None
        if self.comm.rank == 0:
            points, normals = self.membrane.sample_points(surface, uv)
            anchors = self._anchors(uv)
            key = np.ascontiguousarray(uv, dtype=float).tobytes()
        other = self.comm.bcast(key != self.sample_key if self.comm.rank == 0 else None)
        kept = self.sample_anchors
        if other or kept is None or kept.field_mesh is not solution.field_mesh:
            kept = self.sample_anchors = Anchors(solution.placed(), anchors)
            self.sample_key = key
        return membrane_traction(solution, points, normals, kept)

    def solve(self, surface, load: float, step_start: bool = True, same_mesh: bool = False,
              ahead=None) -> MembraneField:
        """The field on surface at load. step_start: the first surface of a voltage step, where the moving mesh may
        be replaced; same_mesh: move the last mesh whatever field_mesh.motion says (a finite difference of the
        field's response must not see a new mesh), and the end of a mesh built ahead; ahead (rank 0's): the
        surface the next solve will be on (the step's probe), meshed on rank 1 if this one needs a new mesh."""
        e = self.scene.electric
        t0 = time.perf_counter()
        mesh_data, error, anchors = None, None, None
        if self.comm.rank == 0:
            mesh_data = self._move(surface, step_start, same_mesh)
        fresh = self.comm.rank == 0 and mesh_data is None
        if fresh and ahead is not None:
            self.counts["ahead_meshes"] += self.ahead.start(self.membrane, self._rounded(ahead), self.mesh_args)
        if fresh:
            mesh_data, error = self._mesh(surface)
            if error is not None or ahead is None or self._survives(ahead):
                self.ahead.drop()  # the probe will not need it: end its gmsh now, not when the probe moves
        if self.comm.rank == 0 and error is None:
            anchors = self._anchors(None)
        wait_for_root(self.comm, poll_s=0.001)  # the other ranks sleep while rank 0 meshes: the child has a core
        error, self.generation = self.comm.bcast((error, self.generation))
        if same_mesh or error is not None:
            self.ahead.drop()
        if error is not None:
            raise RunFailed(f"meshing the field domain at load {load:g} failed: {error}")
        t1 = time.perf_counter()
        dirichlet = None
        if e.applied == "uniform":
            dirichlet = exact_sphere(self.scene, load).box_dirichlet()
        try:
            if self.potential is not None and self.potential_generation == self.generation:
                # a moved mesh: its topology, dof map, forms, matrix and KSP stay, only the points change
                move_mesh(self.potential.field_mesh, None if mesh_data is None else mesh_data.points)
            else:
                if self.potential is not None:
                    self.potential.destroy()
                self.potential = PotentialSolver(import_mesh(mesh_data, self.comm), self.degree, self.solver,
                                                 PC_REUSE_GROWTH)
                self.potential_generation = self.generation
                if self.pending_start is not None and self.generation == 1:  # the mesh restore_base rebuilt
                    self.potential.set_start(*self.pending_start)
                self.pending_start = None
            # a step's first solve builds its own preconditioner (a resumed run starts there without the last one)
            # and starts from the last potential, which state.npz carries
            solution = self.potential.solve(electrical_parameters(self.scene, load), dirichlet, FIELD_RTOL,
                                            fresh=step_start and not same_mesh, warm=WARM_STEP_START or None)
        except RuntimeError as err:  # the Krylov solver's failure, raised on every rank together
            self.potential = None  # its warm start and preconditioner are suspect: the next solve starts afresh
            self.ahead.drop()  # no probe follows
            raise RunFailed(f"field solve at load {load:g} failed: {err}") from None
        t2 = time.perf_counter()
        self.counts["krylov_iterations"] += solution.iterations
        self.counts["pc_setups"] += solution.fresh_preconditioner
        points, normals, area = self.membrane.quadrature_points(surface)
        if self.quadrature_anchors is None or self.quadrature_anchors.field_mesh is not solution.field_mesh:
            self.quadrature_anchors = Anchors(solution.field_mesh, anchors)  # kept while the mesh only moves
        sample = membrane_traction(solution, points, normals, self.quadrature_anchors)
        t3 = time.perf_counter()
        stats = self.comm.bcast(None if mesh_data is None else mesh_data.stats)
        return MembraneField(points, normals, area, sample["jump"], sample["traction"], solution,
                             {"mesh_s": t1 - t0, "solve_s": t2 - t1, "traction_s": t3 - t2, **solution.timings},
                             {"n_dof": int(solution.n_dofs), "n_cells": int(stats.n_cells),
                              "krylov_iterations": int(solution.iterations),
                              "min_quality": float(stats.min_quality)})

    def write_potential(self, solution, path, files=None):
        """potential_<step>.vtu, Phi on both sides with region tags (a collective call; rank 0 writes, or hands it
        to files, a coupling.writer.FileWriter)."""
        from coupling.writer import VTK_TETRA, FileWriter
        from field_fem.output import potential_cells

        cells = potential_cells(solution)
        if cells is not None:
            points, tetrahedra, data, tags = cells
            (files or FileWriter(child=False)).write("vtu", path, points, tetrahedra, VTK_TETRA, data, {"region": tags})
        return path

    def info(self, field: MembraneField) -> dict:
        """results.json `field`: what this method is and how big its last solve was (beside the common keys)."""
        m = self.scene.field_mesh
        return {"method": "fem", "element": m.element, "geometry_order": m.geometry_order,
                "solver": m.solver, "krylov_iterations": field.stats["krylov_iterations"],
                "min_quality": field.stats["min_quality"],
                # on rank 0, which meshes (and calls this): the size of the current mesh and of every mesh made
                "membrane_size_um_used": self.membrane_sizes[-1] if self.membrane_sizes else None,
                "membrane_sizes_um_used": sorted(set(self.membrane_sizes))}
