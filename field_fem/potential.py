"""The phasor potential of eqs. (35)-(39) in the one-eighth model, the membrane a zero-thickness admittance interface.

Phi jumps across the membrane, so Omega_1 and Omega_2 each need their own field. dolfinx 0.5.2 cannot assemble
over sub-meshes, and of the three ways around that we chose (a): a two-field space P x P on the whole mesh, field 0
pinned to zero outside Omega_1 and field 1 outside Omega_2, so the membrane term Y [[Phi]] [[dPhi]] is an interior
facet integral of two continuous fields and needs no facet orientation. (b) duplicating the membrane nodes in the
mesh would need a custom dof map and a mesh that is no longer conforming for dolfinx's ghosting; (c) interior-
penalty DG would replace the exact jump condition by a penalty and cost many more unknowns.
"""
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from field_fem import _dolfinx, units

TAGS = {"cell": 1, "fluid": 2, "membrane": 10, "top": 20, "sym_x": 31, "sym_y": 32, "sym_z": 33,
        "outer_x": 41, "outer_y": 42}
SOLVERS = ("gamg", "mumps", "kept-lu")
# Measured on the Table 3 sphere (rtol 1e-10): GMRES + GAMG, given one constant per field as near-nullspace, needs
# 14 -> 20 iterations (P1) and 25 -> 32 (P2) while the cells grow 13-30 fold, and solves 80k P2 unknowns on 2 ranks
# in 11 s against 85-107 s for MUMPS LU (shared, loaded machine); the two agree to 1e-8. GAMG is the default,
# MUMPS stays selectable as the direct reference.
DEFAULT_SOLVER = "gamg"
# "kept-lu": GMRES on the MUMPS LU of an earlier matrix of the same mesh topology, refactorised when a solve on it
# took more than KEPT_LU_ITERATIONS. Measured on the default coupled run's 56 field solves (10,926 unknowns, load 7,
# docs/field_reuse.md): the LU of each step's first matrix kept for its moves takes 1-6 GMRES iterations a solve
# (131 in all, against 1173 for GAMG reused by PC_REUSE_GROWTH), 17 factorisations, factorisation + Krylov 33 s
# against 67 s in a replay of the solves, 37 against 41 s in a paired run (a factorisation 1.0-1.1 s at load 7).
KEPT_LU_ITERATIONS = 10


@dataclass(frozen=True)
class ElectricalParameters:
    """Table 3 data in SI: conductivities S/m, relative permittivities, C in F/m^2, G in S/m^2, f in Hz, V in V."""

    sigma_in: float
    eps_in: float
    sigma_out: float
    eps_out: float
    membrane_capacitance: float
    frequency: float
    membrane_conductance: float = 0.0
    electrode_capacitance: float = 0.0
    electrode_conductance: float = 0.0
    voltage: float = 0.0

    def __post_init__(self):
        for name in ("sigma_in", "eps_in", "sigma_out", "eps_out", "membrane_capacitance", "frequency",
                     "membrane_conductance", "electrode_capacitance", "electrode_conductance"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not np.isfinite(self.voltage):
            raise ValueError(f"voltage must be finite, got {self.voltage}")
        if self.membrane_conductance == 0 and self.membrane_capacitance * self.frequency == 0:
            raise ValueError("membrane admittance G + i omega C is zero: give membrane_conductance or "
                             f"membrane_capacitance and frequency (got C={self.membrane_capacitance}, "
                             f"f={self.frequency})")


@dataclass(frozen=True)
class FieldMesh:
    """A distributed tetrahedral mesh with its cell and facet meshtags (dolfinx objects, kept inside field_fem)."""

    mesh: object
    cell_tags: object
    facet_tags: object


@dataclass(frozen=True)
class PotentialSolution:
    """Phi on each side (dolfinx Functions, each meaningful on its own region) and the material data in um units."""

    field_mesh: FieldMesh
    phi_in: object
    phi_out: object
    sigma_in: complex  # S/um
    sigma_out: complex  # S/um
    membrane_admittance: complex  # S/um^2
    eps_in: float  # pN/V^2
    eps_out: float  # pN/V^2
    degree: int
    iterations: int  # Krylov iterations (1 for MUMPS)
    n_dofs: int  # size of the two-field system, pinned dofs included
    points: np.ndarray = None  # this rank's mesh nodes it was solved on (the mesh may have moved on since)
    timings: dict = None  # assembly_s, pc_setup_s, linear_solve_s
    fresh_preconditioner: bool = True  # built for this matrix (else kept from an earlier one)

    def placed(self):
        """The field mesh, put back where this solution was computed if it has moved since (call on every rank
        before evaluating the solution)."""
        if self.points is not None:
            _dolfinx.restore_points(self.field_mesh.mesh, self.points)
        return self.field_mesh


def import_mesh(mesh_data, comm=MPI.COMM_WORLD):
    """MeshData (points, cells, cell_tags, facets, facet_tags in gmsh order, read on rank 0 only) -> FieldMesh."""
    error = _mesh_data_error(mesh_data) if comm.rank == 0 else None
    error = comm.bcast(error)  # every rank raises, none is left waiting in create_mesh
    if error:
        raise ValueError(error)
    args = ((mesh_data.points, mesh_data.cells, mesh_data.cell_tags, mesh_data.facets, mesh_data.facet_tags)
            if comm.rank == 0 else (None,) * 5)  # only rank 0 meshes; the others may pass None
    return FieldMesh(*_dolfinx.distributed_mesh(comm, *args))


def _mesh_data_error(mesh_data):
    cells = np.asarray(mesh_data.cells)
    if cells.ndim != 2 or cells.shape[1] not in _dolfinx.TETRAHEDRON_NODES:
        return f"mesh_data.cells must have 4 or 10 nodes per tetrahedron, got shape {cells.shape}"
    for region in ("cell", "fluid"):
        if not np.any(np.asarray(mesh_data.cell_tags) == TAGS[region]):
            return f"mesh_data.cell_tags has no {region} cells (tag {TAGS[region]})"
    if not np.any(np.asarray(mesh_data.facet_tags) == TAGS["membrane"]):
        return f"mesh_data.facet_tags has no membrane facets (tag {TAGS['membrane']})"
    return None


def solve_potential(field_mesh, params, degree=1, solver=DEFAULT_SOLVER, dirichlet=None, rtol=1e-10):
    """Solve eq. (39) for Phi, once (PotentialSolver for a sequence of solves on one moving mesh).

    Top electrode (TOP): Robin eq. (38) with Y_e and the potential params.voltage. z = 0: Phi = V/2, the
    antisymmetry of a grounded bottom electrode. Every other face is insulating (37), the natural condition.
    dirichlet: {facet tag: g(points (n, 3)) -> values (n,)} replaces these conditions on the named tags.
    """
    potential = PotentialSolver(field_mesh, degree, solver)
    try:
        return potential.solve(params, dirichlet, rtol)
    finally:
        potential.destroy()


class PotentialSolver:
    """solve_potential on one mesh topology, for solve after solve while its points move (move_mesh): the space,
    the pinned dofs, the compiled forms, the matrix, the KSP and the last potential (the warm start) are made once.

    reuse_growth: keep the GAMG hierarchy of an earlier matrix until the residual's decades per GMRES iteration fall
    below 1 / reuse_growth of those right after its set-up (solver "kept-lu": keep the LU until a solve on it takes
    more than KEPT_LU_ITERATIONS); 0 builds it at every solve.
    """

    def __init__(self, field_mesh, degree=1, solver=DEFAULT_SOLVER, reuse_growth=0.0):
        if degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {degree}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.field_mesh, self.degree, self.solver, self.reuse_growth = field_mesh, degree, solver, reuse_growth
        msh, cell_tags = field_mesh.mesh, field_mesh.cell_tags
        self.space, self.collapsed = _dolfinx.two_field_space(msh, degree)
        self.actives = [_dolfinx.region_indicator(self.collapsed[k], cell_tags, TAGS[r])
                        for k, r in enumerate(("cell", "fluid"))]
        self.pinned = [_dolfinx.pinned_dofs_bc(self.space, k, self.collapsed[k], self.actives[k]) for k in range(2)]
        self.nullspace = _dolfinx.near_nullspace(self.space, self.collapsed, self.actives)
        self.key, self.system = None, None  # the forms' coefficients and (Dirichlet conditions, potentials, LinearSystem)
        self.fresh_rate = None  # decades per iteration of the first solve with the current preconditioner
        self.setups = 0  # preconditioner set-ups
        self.pending_start = None  # set_start's (w, b) until the system it belongs to is made

    def solve(self, params, dirichlet=None, rtol=1e-10, fresh=False, warm=None) -> "PotentialSolution":
        """Phi for params on the mesh's current points (see solve_potential). fresh: with a preconditioner built
        for this matrix, and (unless warm) from a zero start: a solve that depends on no earlier one. warm (default:
        not fresh): from the last potential, scaled (LinearSystem.solve); a resumed run repeats the uninterrupted
        one if it hands the last potential to set_start."""
        dirichlet = dict(dirichlet or {})
        for tag, values in dirichlet.items():
            if tag not in TAGS.values() or tag == TAGS["membrane"] or not callable(values):
                raise ValueError(f"dirichlet: key {tag!r} must be a boundary facet tag with a callable, "
                                 f"got {values!r}")
        if TAGS["sym_z"] not in dirichlet:
            dirichlet[TAGS["sym_z"]] = lambda x, v=0.5 * params.voltage: np.full(len(x), v)
        f = params.frequency
        sigma_in = units.complex_conductivity(params.sigma_in, params.eps_in, f)
        sigma_out = units.complex_conductivity(params.sigma_out, params.eps_out, f)
        membrane_y = units.admittance(params.membrane_conductance, params.membrane_capacitance, f)
        electrode_y = units.admittance(params.electrode_conductance, params.electrode_capacitance, f)
        electrodes = [] if TAGS["top"] in dirichlet else [(TAGS["top"], electrode_y, params.voltage)]
        fm, space, collapsed = self.field_mesh, self.space, self.collapsed
        # eq. (39) is homogeneous in its coefficients: dividing them by |sigma_in| leaves Phi unchanged and brings
        # the rows from 1e-7 (S/um) to the unit diagonal of the Dirichlet rows, so the Krylov residual weighs both
        # alike
        s = abs(sigma_in)
        key = (sigma_in, sigma_out, membrane_y, electrode_y, tuple(sorted(dirichlet)))
        if key != self.key:
            if self.system is not None:
                self.system[2].destroy()
            a, L, potentials = _dolfinx.jump_forms(space, fm.cell_tags, fm.facet_tags, TAGS, sigma_in / s,
                                                   sigma_out / s, membrane_y / s,
                                                   [(tag, y / s, 0.0) for tag, y, _ in electrodes])
            # the conditions' dofs are the topology's; their values are set per solve (they may depend on the points)
            conditions = [(tag, _dolfinx.FacetCondition(space, k, collapsed[k], self.actives[k], fm.facet_tags, tag))
                          for tag in sorted(dirichlet) for k in range(2)]
            lifted = [c.bc for _, c in conditions]
            system = _dolfinx.LinearSystem(space, collapsed, a, L, self.nullspace, self.solver,
                                           [*self.pinned, *lifted], lifted)
            self.key, self.system = key, (conditions, potentials, system)
            self.fresh_rate = None
            if self.pending_start is not None:
                system.set_start(*self.pending_start)
                self.pending_start = None
        conditions, potentials, system = self.system
        for tag, condition in conditions:
            condition.set(dirichlet[tag])
        for constant, (_, _, potential) in zip(potentials, electrodes):
            constant.value = potential
        reuse = self.reuse_growth > 0 and self.fresh_rate is not None and not fresh
        (phi_in, phi_out), iterations, n_dofs, rate, timings = system.solve(
            rtol, reuse_preconditioner=reuse, warm=not fresh if warm is None else warm)
        if not reuse:
            self.fresh_rate, self.setups = rate, self.setups + 1
        elif (iterations > KEPT_LU_ITERATIONS if self.solver == "kept-lu"
              else rate < self.fresh_rate / self.reuse_growth):
            self.fresh_rate = None  # it has aged: build it again at the next solve
        return PotentialSolution(fm, phi_in, phi_out, sigma_in, sigma_out, membrane_y,
                                 units.permittivity(params.eps_in), units.permittivity(params.eps_out),
                                 self.degree, iterations, n_dofs, _dolfinx.local_points(fm.mesh), timings,
                                 not reuse)

    def start(self):
        """This rank's owned parts (w, b) of the last potential and its right-hand side (None before a solve):
        with set_start, a warm start carried to another PotentialSolver of the same mesh and rank count."""
        return None if self.system is None else self.system[2].start()

    def set_start(self, w, b):
        """The next solve warm-starts from start()'s (w, b) of another solver of this mesh, as that one would."""
        if self.system is None:
            self.pending_start = (w, b)
        else:
            self.system[2].set_start(w, b)

    def destroy(self):
        if self.system is not None:
            self.system[2].destroy()
        self.system, self.key = None, None


def move_mesh(field_mesh, points):
    """Put the mesh's nodes at rank 0's points (n, 3), in the order of the MeshData it was imported from: a moved
    MeshData (meshes.moving) keeps the topology, so the PotentialSolver of this FieldMesh stays valid."""
    _dolfinx.set_points(field_mesh.mesh, points if field_mesh.mesh.comm.rank == 0 else None)
