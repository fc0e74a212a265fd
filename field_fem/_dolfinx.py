"""The one place that calls dolfinx 0.5.2, UFL, basix and PETSc, so that a port to dolfinx 0.9 changes this file only.

Everything else in field_fem works on the plain arrays these functions return.
"""
import functools
import os
import time

# PT-SCOTCH, dolfinx's mesh partitioner, partitions differently from run to run with its threads: three identical
# 2-rank runs gave 5188/5180, 5103/5265 and 5132/5236 owned cells of one box mesh, and so coupled states 2.3e-9 um
# apart (the Krylov solve turns the partition's round-off into differences at its tolerance). One thread: the same
# partition every time, and two 2-rank runs bit-identical (measured, issue 22 item 5). Set here, before dolfinx
# loads, so that every entry point (coupling.run, the benchmarks, the tests' mpirun scripts) partitions alike.
os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")

import basix
import numpy as np
import ufl
from dolfinx import cpp, fem
from dolfinx import mesh as dmesh
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

TETRAHEDRON_NODES = {4: 1, 10: 2}


def distributed_mesh(comm, points, cells, cell_tags, facets, facet_tags):
    """Rank-0 gmsh-ordered arrays -> distributed mesh with cell and facet meshtags (as dolfinx.io.gmshio does).

    Only rank 0's arrays are read; the node count per cell is broadcast, so other ranks may pass empty arrays.
    """
    n_nodes, n_facet_nodes = comm.bcast((np.shape(cells)[1], np.shape(facets)[1]) if comm.rank == 0 else None)
    if comm.rank == 0:
        points = np.asarray(points, dtype=np.float64)
        cells, facets = np.asarray(cells, dtype=np.int64), np.asarray(facets, dtype=np.int64)
        cell_tags, facet_tags = np.asarray(cell_tags, np.int32), np.asarray(facet_tags, np.int32)
    else:
        points = np.zeros((0, 3))
        cells, facets = np.zeros((0, n_nodes), np.int64), np.zeros((0, n_facet_nodes), np.int64)
        cell_tags, facet_tags = np.zeros(0, np.int32), np.zeros(0, np.int32)
    order = TETRAHEDRON_NODES[n_nodes]
    cell = ufl.Cell("tetrahedron", geometric_dimension=3)
    domain = ufl.Mesh(ufl.VectorElement(ufl.FiniteElement("Lagrange", cell, order, variant="equispaced")))
    cells = cells[:, cpp.io.perm_gmsh(dmesh.CellType.tetrahedron, n_nodes)]
    facets = facets[:, cpp.io.perm_gmsh(dmesh.CellType.triangle, n_facet_nodes)]
    msh = dmesh.create_mesh(comm, cells, points, domain)
    tags = []
    for dim, entities, values in ((3, cells, cell_tags), (2, facets, facet_tags)):
        local_entities, local_values = cpp.io.distribute_entity_data(msh._mesh, dim, entities, values)
        msh.topology.create_connectivity(dim, 0)
        msh.topology.create_connectivity(dim, 3)
        adjacency = cpp.graph.AdjacencyList_int32(local_entities)
        tags.append(dmesh.meshtags_from_entities(msh, dim, adjacency, local_values.astype(np.int32)))
    return msh, tags[0], tags[1]


def two_field_space(msh, degree):
    """Lagrange P_degree x P_degree on the whole mesh; field 0 lives in Omega_1, field 1 in Omega_2."""
    element = ufl.FiniteElement("Lagrange", msh.ufl_cell(), degree)
    space = fem.FunctionSpace(msh, ufl.MixedElement([element, element]))
    collapsed = [space.sub(k).collapse() for k in range(2)]
    return space, [(sub_space, np.asarray(to_parent, dtype=np.int32)) for sub_space, to_parent in collapsed]


def region_indicator(collapsed, cell_tags, tag):
    """1 on every (owned or ghost) dof of a cell tagged `tag`, summed over ranks so that all copies agree."""
    space = collapsed[0]
    indicator = fem.Function(space)
    dofs = fem.locate_dofs_topological(space, 3, cell_tags.indices[cell_tags.values == tag])
    indicator.x.array[dofs] = 1.0
    indicator.x.scatter_reverse(cpp.la.ScatterMode.add)
    indicator.x.scatter_forward()
    return indicator.x.array.real > 0.5


def pinned_dofs_bc(space, field, collapsed, active):
    """Phi_field = 0 on the dofs outside the field's region, which no integral touches."""
    sub_space, to_parent = collapsed
    local = np.flatnonzero(~active).astype(np.int32)
    zero = fem.Function(sub_space)
    return fem.dirichletbc(zero, [to_parent[local].astype(np.int32), local], space.sub(field))


def _links(adjacency, entities):
    """All links of the given entities of an adjacency list, concatenated (vectorised links())."""
    offsets = adjacency.offsets
    starts, counts = offsets[entities], offsets[np.asarray(entities) + 1] - offsets[entities]
    first = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    return adjacency.array[first + np.arange(counts.sum())]


def _cells_at_facets(msh, facets):
    msh.topology.create_connectivity(2, 3)
    return np.unique(_links(msh.topology.connectivity(2, 3), facets)).astype(np.int32)


class FacetCondition:
    """Phi_field = values(x) on the facets tagged `tag` (only the dofs of the field's own region). The dofs are
    located and the condition made once per mesh topology (0.065 s a solve for the two of z = 0 at load 5); `set`
    interpolates the values on the current points."""

    def __init__(self, space, field, collapsed, active, facet_tags, tag):
        sub_space, _ = collapsed
        facets = facet_tags.indices[facet_tags.values == tag]
        parent, local = fem.locate_dofs_topological((space.sub(field), sub_space), 2, facets)
        keep = active[local]
        self.data = fem.Function(sub_space)
        # only the cells at these facets: the data need not exist elsewhere (the exact sphere's is singular at r = 0)
        self.cells = _cells_at_facets(space.mesh, facets)
        self.bc = fem.dirichletbc(self.data, [parent[keep].astype(np.int32), local[keep].astype(np.int32)],
                                  space.sub(field))

    def set(self, values):
        self.data.interpolate(lambda x: np.asarray(values(x.T), dtype=np.complex128) * np.ones(x.shape[1]),
                              cells=self.cells)


def jump_forms(space, cell_tags, facet_tags, tags, sigma_in, sigma_out, membrane_admittance, electrodes):
    """Sesquilinear and linear forms of eq. (39) with a zero-thickness membrane, and the electrodes' potential
    Constants (set their .value to change Phi_i without compiling the forms again).

    electrodes: [(facet tag, Y_e, Phi_i)], each on the fluid side (field 1). u('+') of a continuous field is the
    same on both sides of the membrane facet, so the restriction only satisfies UFL and needs no orientation.
    """
    msh = space.mesh
    u_in, u_out = ufl.TrialFunctions(space)
    v_in, v_out = ufl.TestFunctions(space)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags)
    dS = ufl.Measure("dS", domain=msh, subdomain_data=facet_tags)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)

    def constant(value):
        return fem.Constant(msh, PETSc.ScalarType(value))

    a = (constant(sigma_in) * ufl.inner(ufl.grad(u_in), ufl.grad(v_in)) * dx(tags["cell"])
         + constant(sigma_out) * ufl.inner(ufl.grad(u_out), ufl.grad(v_out)) * dx(tags["fluid"])
         + constant(membrane_admittance) * ufl.inner(u_out("+") - u_in("+"), v_out("+") - v_in("+"))
         * dS(tags["membrane"]))
    L = ufl.inner(constant(0.0), v_out) * ds
    potentials = []
    for tag, admittance, potential in electrodes:  # eq. (38) as a Robin term
        potentials.append(constant(potential))
        a += constant(admittance) * ufl.inner(u_out, v_out) * ds(tag)
        L += constant(admittance) * potentials[-1] * ufl.conj(v_out) * ds(tag)
    return fem.form(a), fem.form(L), potentials


def near_nullspace(space, collapsed, actives):
    """One normalised indicator vector per field: the constants that GAMG must keep on its coarse levels."""
    vectors = []
    for (sub_space, to_parent), active in zip(collapsed, actives):
        w = fem.Function(space)
        w.x.array[to_parent[active]] = 1.0
        vector = w.vector.copy()  # w.vector only wraps w's array, which dies with w
        vector.normalize()
        vectors.append(vector)
    return PETSc.NullSpace().create(vectors=vectors, comm=space.mesh.comm)


def set_points(msh, points):
    """Move the mesh's geometry nodes to rank 0's points (n, 3), in the order the mesh was made from (a
    collective call; the topology, the dof maps and everything built on them stay)."""
    points = msh.comm.bcast(np.asarray(points, dtype=np.float64) if msh.comm.rank == 0 else None)
    msh.geometry.x[:, :points.shape[1]] = points[np.asarray(msh.geometry.input_global_indices, dtype=np.int64)]


def local_points(msh):
    """A copy of this rank's geometry nodes: with restore_points, what a solution on a moved mesh was computed on."""
    return msh.geometry.x.copy()


def restore_points(msh, x):
    if not np.array_equal(msh.geometry.x, x):
        msh.geometry.x[:] = x


# GMRES + GAMG multiply by the matrix on the free dofs' pattern (LinearSystem._free_matrix); False: by the full one
# (the same numbers, slower: kept for the test that says so)
FREE_PATTERN = True


class LinearSystem:
    """A w = b of one mesh topology, one pair of forms and one set of Dirichlet conditions (their values may change),
    reused while the mesh's points move: the matrix and its sparsity, the vector, the KSP and (GMRES + GAMG) the
    preconditioner, and w, the last solution, the next warm start. solver 'gamg' (GMRES + smoothed aggregation),
    'mumps' (direct LU, refactorised at every solve) or 'kept-lu' (GMRES on a MUMPS LU of an earlier matrix,
    refactorised when reuse_preconditioner is False).

    bcs: every solve's conditions; lifted: those of them whose values are not zero (the pinned dofs' zeros lift
    nothing, and their cells are most of the mesh: apply_lifting took 0.034 s a solve over them)."""

    def __init__(self, space, collapsed, a, L, nullspace, solver, bcs, lifted):
        self.space, self.collapsed, self.a, self.L, self.solver = space, collapsed, a, L, solver
        self.bcs, self.lifted = list(bcs), list(lifted)
        self.A = fem_petsc.create_matrix(a)
        self.A.setNearNullSpace(nullspace)
        self.free = None  # gamg: the matrix on the free dofs' pattern (made at the first assembly)
        self.b = fem_petsc.create_vector(L)
        self.b_last = self.b.duplicate()
        self.w = fem.Function(space)
        self.solved = False  # w holds a solution (else the zero start)
        self.ksp = None
        self._new_ksp()

    def _new_ksp(self):
        """A KSP made afresh. A fresh GAMG solve (no earlier one reused) gets one: GAMG set up again on a KSP that
        has preconditioned other matrices is not bit for bit a set-up on a new one (measured: decades per
        iteration 0.712 against 0.686 on one matrix), and a resumed run, which makes its KSP at the step start,
        must repeat the uninterrupted run. What it costs: a set-up from scratch, 0.08 s against 0.03 s on the used
        KSP, so the default run's 17 set-ups take 1.3-1.6 s instead of 19 in 0.5-0.7 s (idle, 2026-12-21)."""
        if self.ksp is not None:
            self.ksp.destroy()
        ksp = self.ksp = PETSc.KSP().create(self.space.mesh.comm)
        ksp.setOperators(self.A)
        solver = self.solver
        if solver in ("mumps", "kept-lu"):
            ksp.setType("preonly" if solver == "mumps" else "gmres")
            ksp.getPC().setType("lu")
            ksp.getPC().setFactorSolverType("mumps")
        else:
            ksp.setType("gmres")
            ksp.setGMRESRestart(200)
            ksp.getPC().setType("gamg")
            # GMRES and the finest level's smoother multiply by `free` (Amat), GAMG coarsens A (Pmat)
            ksp.getPC().setUseAmat(True)
        ksp.setOptionsPrefix("field_")  # PETSc options -field_... may override, e.g. for a solver study
        ksp.setFromOptions()
        # reset at every solve: the decades per iteration below are this solve's, not those of every solve since
        # the KSP was made (the reuse rule compares them)
        ksp.setConvergenceHistory(reset=True)

    def _free_matrix(self):
        """A copy of the assembled A on the couplings of the free dofs and the diagonal only. The two-field space
        stores every cell's 20 x 20 block, but the pinned dofs' rows and columns (half the dofs) and the Dirichlet
        ones are zero off the diagonal after assembly: 163k of A's 576k entries on the default mesh. A product with
        it is A's to the last bit (the dropped terms are exact zeros in a sum PETSc's AIJ kernel adds in column
        order; I-nodes off, whose kernel pairs terms), in 0.4 ms against 1.4 ms (one rank, 10,926 unknowns)."""
        A = self.A
        indptr, columns, values = A.getValuesCSR()
        first, last = A.getOwnershipRange()
        index_map = self.space.dofmap.index_map
        owned = []
        for bc in self.bcs:
            dofs, n_owned = bc.dof_indices()
            owned.append(index_map.local_to_global(np.asarray(dofs[:n_owned], dtype=np.int32)))
        fixed = np.zeros(A.getSize()[0], dtype=bool)
        fixed[np.concatenate(self.space.mesh.comm.allgather(np.concatenate(owned)))] = True
        rows = np.repeat(np.arange(first, last), np.diff(indptr))
        keep = (~fixed[rows] & ~fixed[columns]) | (rows == columns)
        counts = np.bincount(rows[keep] - first, minlength=last - first)
        self.csr = (np.concatenate([[0], np.cumsum(counts)]).astype(PETSc.IntType),
                    columns[keep].astype(PETSc.IntType))
        local = (self.csr[1] >= first) & (self.csr[1] < last)
        diagonal_block = np.bincount(rows[keep][local] - first, minlength=last - first).astype(PETSc.IntType)
        M = PETSc.Mat().create(A.getComm())
        M.setSizes(A.getSizes())
        M.setType("aij")
        M.setPreallocationNNZ((diagonal_block, (counts - diagonal_block).astype(PETSc.IntType)))
        M.setOption(PETSc.Mat.Option.USE_INODES, False)  # set on the made blocks, before their assembly
        M.setLGMap(*A.getLGMap())
        M.setValuesCSR(*self.csr, values[keep])
        M.assemble()
        # dolfinx then assembles into it directly: the entries outside its pattern (all zero) are dropped
        M.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATIONS, False)
        M.setNearNullSpace(A.getNearNullSpace())
        return M

    def solve(self, rtol, reuse_preconditioner=False, warm=True):
        """Assemble on the current points and solve; (w's two fields, iterations, size, timings).

        warm: start from the last solution scaled by the least-squares ratio of the right-hand sides (eq. 39 is
        linear in the applied potential, so across a voltage step the scaled guess is as close as within one).
        """
        t0 = time.perf_counter()
        A, b, bcs = self.A, self.b, self.bcs
        reuse = bool(reuse_preconditioner and self.solved)
        if self.free is None:
            A.zeroEntries()
            fem_petsc.assemble_matrix(A, self.a, bcs=bcs)
            A.assemble()
            if self.solver == "gamg" and FREE_PATTERN:
                self.free = self._free_matrix()
        else:
            self.free.zeroEntries()
            fem_petsc.assemble_matrix(self.free, self.a, bcs=bcs)
            self.free.assemble()
            if not reuse:  # GAMG's Pmat, read by its set-up only: A's other entries are its first assembly's zeros
                A.setValuesCSR(*self.csr, self.free.getValuesCSR()[2])
                A.assemble()
        b.copy(self.b_last)
        with b.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(b, self.L)
        fem_petsc.apply_lifting(b, [self.a], [self.lifted])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(b, bcs)
        t1 = time.perf_counter()
        iterative = self.solver != "mumps"
        if self.solver == "gamg" and not reuse:
            self._new_ksp()  # not for the LUs: a kept KSP keeps MUMPS's symbolic analysis, 0.08 s a factorisation
        ksp, w = self.ksp, self.w.vector
        ksp.setOperators(A if self.free is None else self.free, A)
        if iterative:
            ksp.setTolerances(rtol=rtol, atol=0.0, max_it=1000)
            ksp.getPC().setReusePreconditioner(reuse)
        start = warm and iterative and self.solved
        if start:
            last = self.b_last.norm() ** 2
            w.scale(b.dot(self.b_last) / last if last > 0 else 0.0)  # b_last^H b / |b_last|^2
        else:
            w.set(0.0)
        ksp.setInitialGuessNonzero(start)
        ksp.setUp()
        pc = ksp.getPC()
        if self.free is not None and not reuse and pc.getType() == "gamg" and pc.getMGLevels() > 1:
            # the finest smoother's Jacobi is set up again from its Pmat at every solve on changed values (the
            # reused ones too): from `free`, whose diagonal is A's, so that A need not follow the reused solves
            pc.getMGSmoother(pc.getMGLevels() - 1).setOperators(self.free, self.free)
        t2 = time.perf_counter()
        ksp.solve(b, w)
        t3 = time.perf_counter()
        if ksp.getConvergedReason() <= 0:
            self.solved = False
            raise RuntimeError(f"linear solver {self.solver} did not converge (reason {ksp.getConvergedReason()})")
        self.w.x.scatter_forward()
        self.solved = True
        history = ksp.getConvergenceHistory()
        # decades of the (preconditioned) residual per iteration: what a reused preconditioner keeps or loses
        rate = float(np.log10(history[0] / history[-1]) / (len(history) - 1)) if len(history) > 1 and history[-1] > 0 \
            else np.inf
        return (self._fields(), ksp.getIterationNumber(), A.getSize()[0], rate,
                {"assembly_s": t1 - t0, "pc_setup_s": t2 - t1, "linear_solve_s": t3 - t2})

    def start(self):
        """(w, b): this rank's owned parts of the last solution and of its right-hand side (copies), what the next
        warm start is made of (None before a solve)."""
        if not self.solved:
            return None
        return self.w.vector.getArray(readonly=True).copy(), self.b.getArray(readonly=True).copy()

    def set_start(self, w, b):
        """Make (w, b) of `start` (this rank's owned parts) the last solution and right-hand side, as if this system had
        solved them: the next warm start is then the one the system that did would make, bit for bit."""
        self.w.vector.setArray(w)  # the owned part (GMRES reads no ghost), then the ghosts from their owners
        self.w.x.scatter_forward()
        self.b.setArray(b)
        self.solved = True

    def _fields(self):
        """w's two fields on the kept collapsed spaces (Function.collapse would build each space's dof map again,
        0.01 s a field): new Functions, since a solution outlives the next solve."""
        fields = []
        for sub_space, to_parent in self.collapsed:
            u = fem.Function(sub_space)
            u.x.array[:] = self.w.x.array[to_parent]
            fields.append(u)
        return fields

    def destroy(self):
        for petsc_object in (self.ksp, self.A, self.free, self.b, self.b_last):
            if petsc_object is not None:
                petsc_object.destroy()


def owned_cells_near(cell_tags, facet_tags, region_tag, facet_tag):
    """Owned cells of a region that share at least one vertex with the facets tagged facet_tag."""
    msh = cell_tags.mesh
    msh.topology.create_connectivity(2, 0)
    msh.topology.create_connectivity(0, 3)
    facets = facet_tags.indices[facet_tags.values == facet_tag]
    f2v, v2c = msh.topology.connectivity(2, 0), msh.topology.connectivity(0, 3)
    touching = np.unique(_links(v2c, np.unique(_links(f2v, facets))))
    region = cell_tags.indices[cell_tags.values == region_tag]
    n_owned = msh.topology.index_map(3).size_local
    cells = np.intersect1d(touching, region)
    return cells[cells < n_owned].astype(np.int32)


def cell_polynomials(u, cells):
    """Geometry nodes (n_c, n_g, 3) and dof values (n_c, n_d) of u on the given local cells (basix order)."""
    msh = u.function_space.mesh
    x_dofs = msh.geometry.dofmap.array.reshape(msh.geometry.dofmap.num_nodes, -1)
    dofs = u.function_space.dofmap.list.array.reshape(-1, u.function_space.dofmap.dof_layout.num_dofs)
    return msh.geometry.x[x_dofs[cells]], u.x.array[dofs[cells]]


def cell_vertex_input_indices(msh, cells):
    """(n, 4) indices, in the point array the mesh was made from, of the given local cells' vertices (dolfinx's
    reference order: the first four geometry nodes)."""
    x_dofs = msh.geometry.dofmap.array.reshape(msh.geometry.dofmap.num_nodes, -1)
    return np.asarray(msh.geometry.input_global_indices, dtype=np.int64)[x_dofs[cells, :4]]


@functools.lru_cache(maxsize=None)
def _lagrange_element(degree):
    return basix.create_element(basix.ElementFamily.P, basix.CellType.tetrahedron, degree,
                                basix.LagrangeVariant.equispaced)


def lagrange_tabulate(degree, X):
    """Lagrange basis on the reference tetrahedron at X (n, 3): values (n, n_b) and gradients (n, n_b, 3)."""
    table = _lagrange_element(degree).tabulate(1, np.ascontiguousarray(X, dtype=np.float64))[..., 0]
    return table[0], np.moveaxis(table[1:4], 0, -1)


def region_l2_error(u, cell_tags, tag, exact, raise_degree=2):
    """(int_{Omega_tag} |u - exact|^2 dx)^(1/2), exact(points (n, 3)) interpolated at degree + raise_degree."""
    msh = u.function_space.mesh
    degree = u.function_space.ufl_element().degree() + raise_degree
    exact_h = fem.Function(fem.FunctionSpace(msh, ("Lagrange", degree)))
    cells = cell_tags.indices[cell_tags.values == tag]  # exact need only exist on its own side
    exact_h.interpolate(lambda x: np.asarray(exact(x.T), dtype=np.complex128), cells=cells)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags)
    error = fem.form(ufl.inner(u - exact_h, u - exact_h) * dx(tag))
    return np.sqrt(abs(msh.comm.allreduce(fem.assemble_scalar(error), op=MPI.SUM)))


def membrane_l2_error(u_in, u_out, facet_tags, tag, exact_jump, raise_degree=2):
    """(int_gamma_h |(u_out - u_in) - exact_jump|^2 dS)^(1/2) over the FEM membrane facets."""
    msh = u_in.function_space.mesh
    degree = u_in.function_space.ufl_element().degree() + raise_degree
    exact_h = fem.Function(fem.FunctionSpace(msh, ("Lagrange", degree)))
    exact_h.interpolate(lambda x: np.asarray(exact_jump(x.T), dtype=np.complex128),
                        cells=_cells_at_facets(msh, facet_tags.indices[facet_tags.values == tag]))
    dS = ufl.Measure("dS", domain=msh, subdomain_data=facet_tags)
    e = (u_out - u_in - exact_h)("+")
    error = fem.form(ufl.inner(e, e) * dS(tag))
    return np.sqrt(abs(msh.comm.allreduce(fem.assemble_scalar(error), op=MPI.SUM)))


def cell_vertex_values(functions, cell_tags):
    """Each owned cell's four vertices, the functions' values there and the cell's tag, gathered on rank 0.

    Vertices are repeated per cell, so a function that lives on one region only (zero elsewhere) stays sharp at the
    membrane. Returns (points (4 n, 3), values [(4 n,) complex], tags (n,)) on rank 0 and None elsewhere.
    """
    msh = functions[0].function_space.mesh
    n_owned = msh.topology.index_map(3).size_local
    points, values = None, []
    for u in functions:
        V = u.function_space
        dofs = V.dofmap.list.array.reshape(n_owned + msh.topology.index_map(3).num_ghosts, -1)[:n_owned, :4]
        if points is None:  # Lagrange puts the vertex dofs first in each cell
            points = V.tabulate_dof_coordinates()[dofs].reshape(-1, 3)
        values.append(u.x.array[dofs].reshape(-1))
    tags = np.zeros(n_owned, dtype=np.int32)
    owned = cell_tags.indices < n_owned
    tags[cell_tags.indices[owned]] = cell_tags.values[owned]
    gathered = msh.comm.gather((points, values, tags), root=0)
    if msh.comm.rank != 0:
        return None
    return (np.concatenate([g[0] for g in gathered]),
            [np.concatenate([g[1][k] for g in gathered]) for k in range(len(functions))],
            np.concatenate([g[2] for g in gathered]))


def tagged_measure(field_mesh, dim, tag):
    """Volume (dim 3), interior-facet area or boundary-facet area (dim 2) of the entities tagged `tag`."""
    msh = field_mesh.mesh
    one = fem.Constant(msh, PETSc.ScalarType(1.0))
    if dim == 3:
        measure = ufl.Measure("dx", domain=msh, subdomain_data=field_mesh.cell_tags)(tag)
    else:
        interior = ufl.Measure("dS", domain=msh, subdomain_data=field_mesh.facet_tags)(tag)
        boundary = ufl.Measure("ds", domain=msh, subdomain_data=field_mesh.facet_tags)(tag)
        return sum(msh.comm.allreduce(fem.assemble_scalar(fem.form(f)), op=MPI.SUM).real
                   for f in (one("+") * interior, one * boundary))
    return msh.comm.allreduce(fem.assemble_scalar(fem.form(one * measure)), op=MPI.SUM).real
