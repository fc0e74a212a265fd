"""Eq. (39) on the octant patches: the phasor potential with the membrane admittance jump, solved directly.

Boundary conditions, as in field_fem.potential: z = 0 (v = 0 faces of both patches) Phi = V/2, the antisymmetry of a
grounded bottom electrode; the top electrode z = Lz (fluid w = 1, u > u1, v > v1) Robin eq. (38) with Y_e and V;
every other face insulating (37), the natural condition. `dirichlet` = {"sym_z" | "top" | "outer_x" | "outer_y":
g(points (n, 3)) -> values (n,)} replaces these conditions on the named faces (the sphere scene's exact data).
Dirichlet data enter by L2 projection onto each face's trace space, the unknowns already fixed kept.
"""
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from field_iga.assembly import face_mass, load_vector, membrane_blocks, sparse_matrix, stiffness_blocks
from field_iga.operator import DEFAULT_RULE, FieldOperator, QuadratureRule, operator_for, outer_ranges
from field_iga.space import Discretisation, basis_at

FACES = ("sym_z", "top", "outer_x", "outer_y")
SOLVERS = ("mumps", "splu")


@dataclass(frozen=True)
class Media:
    """Coefficients in the solver's units (um, V, pN): sigma* in S/um, admittances in S/um^2, eps in pN/V^2."""

    sigma_in: complex
    sigma_out: complex
    membrane_admittance: complex
    eps_in: float
    eps_out: float
    electrode_admittance: complex = 0.0
    voltage: float = 0.0


@dataclass
class IgaPotential:
    discretisation: Discretisation
    media: Media
    coefficients: np.ndarray  # (n_dof,) complex, control values of Phi
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    operator: FieldOperator | None = None  # the run's operator it was assembled with (its traces are kept there)

    def values(self, side, u, v, w, gradient=False):
        """Phi (and its parametric gradient (n, 3)) on side "in" or "out" at patch parameters."""
        ps = self.discretisation.sides[side]
        dofs, N, dN = basis_at(ps, np.ravel(u), np.ravel(v), np.ravel(w))
        c = self.coefficients[dofs]
        phi = np.einsum("na,na->n", N, c)
        return (phi, np.einsum("nak,na->nk", dN, c)) if gradient else phi


def _project(parts, fixed, n):
    """L2 projection of the data onto the unknowns the face parts touch, those already in `fixed` kept; parts are
    (mass blocks, loads) lists of (dofs (c, n_loc), values)."""
    blocks, loads = [], []
    for b, f in parts:
        blocks += b
        loads += f
    M = sparse_matrix(blocks, n)
    rhs = load_vector(loads, n)
    # the face's own functions: every local function of a face cell is listed, those vanishing on it have no mass
    diagonal = M.diagonal().real
    touched = np.flatnonzero(diagonal > 1e-12 * diagonal.max())
    is_known = np.isin(touched, np.fromiter(fixed.keys(), int, len(fixed)))
    known, free = touched[is_known], touched[~is_known]
    x_known = np.array([fixed[t] for t in known.tolist()], dtype=complex)
    if len(free):
        M_free = M[free]
        rhs_free = rhs[free] - (M_free[:, known] @ x_known if len(known) else 0.0)
        values = splu(M_free[:, free].tocsc().astype(complex)).solve(rhs_free.astype(complex))
        fixed.update(zip(free.tolist(), values))


def _check_dirichlet(dirichlet, media):
    dirichlet = dict(dirichlet or {})
    for key in dirichlet:
        if key not in FACES or not callable(dirichlet[key]):
            raise ValueError(f"dirichlet: key {key!r} must be one of {FACES} with a callable")
    dirichlet.setdefault("sym_z", lambda x, v=0.5 * media.voltage: np.full(len(x), v, dtype=complex))
    return dirichlet


def _assemble(d, media, dirichlet, op, stats):
    """A (CSR, complex), rhs and the Dirichlet values {unknown: value} of eq. (39) from the run's FieldOperator."""
    n = d.n_dof
    # eq. (39) is homogeneous in its coefficients: dividing them by |sigma_in| leaves Phi unchanged
    s = abs(media.sigma_in)
    data = (media.sigma_in / s) * op.stiffness("interior", d.interior.patch, stats)
    data = data + (media.sigma_out / s) * op.stiffness("fluid", d.fluid.patch, stats)
    data += (media.membrane_admittance / s) * op.membrane_term(d)
    rhs = np.zeros(n, dtype=complex)
    if "top" not in dirichlet:
        ye = media.electrode_admittance / s
        mass, load = op.electrode(d)
        data += ye * mass
        rhs += ye * media.voltage * load
    fixed = {}
    patch = {"interior": d.interior.patch, "fluid": d.fluid.patch}

    def part(side, face):
        f = op.faces[(side, face)]
        return [(f.dofs, f.dofs, f.mass(patch[side]))], [(f.dofs, f.load(patch[side], dirichlet[face]))]

    _project([part("interior", "sym_z"), part("fluid", "sym_z")], fixed, n)
    outer = [part("fluid", f) for f in FACES[1:] if f in dirichlet]
    if outer:
        _project(outer, fixed, n)
    return op.pattern.matrix(data), rhs, fixed


REUSE_ITERATIONS = 10  # GMRES iterations on a kept factorisation beyond which this system is factorised afresh
# GMRES on a kept factorisation: relative residual |b - A x| / |b|. The system is ill-conditioned (measured on the
# sphere test case: residual 1e-11 left the coefficients 2e-4 off the direct solve's, 1e-14 left 2.6e-7 off).
RTOL = 1e-13


def _linear_solve(A, b, solver, kept=None):
    """x of the complex symmetric (not Hermitian) system A x = b, and the Krylov iterations.

    mumps: PETSc's MUMPS LDL^T on one process (petsc4py imported here, so that field_iga's modules import no PETSc),
    directly, or as the right preconditioner of GMRES: with `kept` (a dict of the run, one per free system) the
    factorisation of an earlier membrane is kept, and the system of a nearby membrane takes a few GMRES iterations
    on it instead of a factorisation. Measured on the coupled scene's default (2,840 free unknowns, load 8 on 2
    cores), a factorisation of the resting cell kept for cells stretched by 0.2, 1, 3, 10 %: 4, 6, 7, 10
    iterations, 0.10-0.24 s against 0.48 s (one case 1.0 s) for a factorisation, the solution within 3e-12 of
    SuperLU's. Beyond REUSE_ITERATIONS the system is factorised and solved directly. splu: scipy's SuperLU."""
    if solver == "splu":
        return splu(sp.csc_matrix(A, dtype=complex)).solve(b), 0
    from petsc4py import PETSc

    kept = {} if kept is None else kept
    indptr, indices = A.indptr.astype(PETSc.IntType), A.indices.astype(PETSc.IntType)
    if "ksp" not in kept:
        M = PETSc.Mat().createAIJ(size=A.shape, csr=(indptr, indices, A.data), comm=PETSc.COMM_SELF)
        M.setOption(PETSc.Mat.Option.SYMMETRIC, True)  # complex symmetric: MUMPS sym = 2, LDL^T
        ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        ksp.setOperators(M)
        pc = ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        kept.update(M=M, ksp=ksp, vectors=M.createVecs(), reuse=False)
    else:
        kept["M"].setValuesCSR(indptr, indices, A.data)  # the free system's pattern is the run's: values only
        kept["M"].assemble()
    ksp, (rhs, x) = kept["ksp"], kept["vectors"]
    rhs.array[:] = b
    iterations, solved = 0, False
    if kept["reuse"]:
        ksp.setType("gmres")  # set per solve: a change of type resets the type's options
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        ksp.setTolerances(rtol=RTOL, atol=0.0, max_it=REUSE_ITERATIONS)
        ksp.getPC().setReusePreconditioner(True)
        ksp.solve(rhs, x)
        iterations = ksp.getIterationNumber()
        solved = ksp.getConvergedReason() > 0 and iterations <= REUSE_ITERATIONS
    if not solved:  # the first system, or the kept factorisation too far off: factorise this one, solve directly
        ksp.getPC().setReusePreconditioner(False)
        ksp.setType("preonly")
        ksp.solve(rhs, x)
    kept["reuse"] = True
    return x.array.copy(), int(iterations)


def solve_potential(discretisation: Discretisation, media: Media, dirichlet=None, rule: QuadratureRule = DEFAULT_RULE,
                    solver: str = "mumps", operator: FieldOperator | None = None) -> IgaPotential:
    """Assemble eq. (39) with the run's FieldOperator (field_iga.operator: built once per discretisation structure
    and kept) and solve it directly (solver mumps or splu)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver: {solver!r} must be one of {SOLVERS}")
    dirichlet = _check_dirichlet(dirichlet, media)
    t0 = time.perf_counter()
    d, n, stats = discretisation, discretisation.n_dof, {}
    op = operator or operator_for(d, rule)
    t_op = time.perf_counter()
    A, rhs, fixed = _assemble(d, media, dirichlet, op, stats)
    t1 = time.perf_counter()
    free_key = (solver, np.sort(np.fromiter(fixed.keys(), int, len(fixed))).tobytes())
    x = _solve_fixed(A, rhs, fixed, n, solver, stats, op.linear.setdefault(free_key, {}))
    t2 = time.perf_counter()
    return IgaPotential(d, media, x, {"assembly_s": t1 - t0, "operator_s": t_op - t0, "solve_s": t2 - t1}, stats, op)


def _solve_fixed(A, rhs, fixed, n, solver, stats, kept=None):
    known = np.fromiter(fixed.keys(), int, len(fixed))
    x = np.zeros(n, dtype=complex)
    x[known] = np.fromiter(fixed.values(), complex, len(fixed))
    free = np.setdiff1d(np.arange(n), known)
    A_free = A[free]  # CSR: rows sliced once
    b = rhs[free] - A_free[:, known] @ x[known]
    x[free], iterations = _linear_solve(A_free[:, free].tocsr(), b, solver, kept)
    stats.update({"n_dof": int(n), "n_free": int(len(free)), "nnz": int(A.nnz), "krylov_iterations": iterations,
                  "residual": float(np.linalg.norm(A_free @ x - rhs[free]) / max(np.linalg.norm(b), 1e-300))})
    return x


def solve_potential_reference(discretisation: Discretisation, media: Media, dirichlet=None) -> IgaPotential:
    """The former assembly, kept as the independent check of the fast one (tests, benchmarks.field_iga): cells split
    at the map's knots too, per-point trivariate outer products (field_iga.assembly), SuperLU."""
    dirichlet = _check_dirichlet(dirichlet, media)
    t0 = time.perf_counter()
    d, n, stats = discretisation, discretisation.n_dof, {}
    s = abs(media.sigma_in)
    blocks = stiffness_blocks(d.interior, media.sigma_in / s, stats=stats)
    blocks += stiffness_blocks(d.fluid, media.sigma_out / s, stats=stats)
    blocks += membrane_blocks(d, media.membrane_admittance / s)
    rhs = np.zeros(n, dtype=complex)
    if "top" not in dirichlet:
        ye = media.electrode_admittance / s
        b, f = face_mass(d.fluid, {2: 1.0}, outer_ranges(d.patches.frame, "top"), ye,
                         data=lambda x: np.full(len(x), media.voltage))
        blocks += b
        rhs += load_vector(f, n)
    A = sparse_matrix(blocks, n)
    fixed = {}

    g = dirichlet["sym_z"]
    _project([face_mass(d.interior, {1: 0.0}, {}, 1.0, data=g), face_mass(d.fluid, {1: 0.0}, {}, 1.0, data=g)],
             fixed, n)
    outer = [face_mass(d.fluid, {2: 1.0}, outer_ranges(d.patches.frame, f), 1.0, data=dirichlet[f])
             for f in FACES[1:] if f in dirichlet]
    if outer:
        _project(outer, fixed, n)
    t1 = time.perf_counter()
    x = _solve_fixed(A, rhs, fixed, n, "splu", stats)
    t2 = time.perf_counter()
    return IgaPotential(d, media, x, {"assembly_s": t1 - t0, "solve_s": t2 - t1}, stats)
