"""Maxwell-stress traction (eqs. 45-51) on the membrane, at membrane parameters (u, v) directly.

Both patches have the membrane as a face with the membrane's own (u, v) (interior w = 1, fluid w = 0), so a shell
quadrature point is evaluated where it is: no point location, no candidate search. E_tau is the surface gradient
of each side's trace (eq. 50), E_n comes from the interface law (eq. 51); field_fem.maxwell (plain numpy) turns them
into <tau> (eq. 47) and f_gamma = [[<tau> n]] (eq. 45), so both methods share one implementation of those equations.

The basis at the sampled (u, v) does not change while the membrane moves: `MembraneTrace` keeps it, per parameter
set, in the run's FieldOperator (field_iga.operator), as sparse rows, so that a sample is a few sparse products.
Measured at the coupled scene's default (7,056 shell points; docs/field_iga_cost.md): 0.14 s CPU a sample with
the trivariate basis formed at every call, against the trace's build once and then a few ms a sample.
"""
import numpy as np
import scipy.sparse as sp

from field_fem import maxwell
from field_iga.operator import operator_for
from field_iga.space import basis_at

TRACES_KEPT = 4  # parameter sets per operator: the shell's quadrature points, the ParaView grid, a few more


def _rows(dofs, tables, n_columns):
    """CSR (len(tables) n, n_columns) whose row block k holds tables[k] (n, n_loc) at the columns dofs (n, n_loc),
    written directly (the rows are in order; a column repeated by collapsed unknowns is summed by the product)."""
    n, n_loc = dofs.shape
    k = len(tables)
    return sp.csr_matrix((np.concatenate([t.ravel() for t in tables]), np.tile(dofs.ravel(), k),
                          np.arange(0, k * n * n_loc + 1, n_loc)), shape=(k * n, n_columns))


def _face_rows(ps, u, v, w, n_columns):
    """(Phi, Phi_,u, Phi_,v) rows of a patch's basis at (u, v) on its face w (field_iga.space.basis_at); the w
    functions that vanish on the face (all but one) are dropped from the rows."""
    dofs, N, dN = basis_at(ps, u, v, np.full(len(u), w))
    rows = _rows(dofs, [N, dN[:, :, 0], dN[:, :, 1]], n_columns)
    rows.eliminate_zeros()
    return rows


class MembraneTrace:
    """The membrane's rational basis (x, x_,u, x_,v) and each side's trace basis (Phi, Phi_,u, Phi_,v: the gradient
    across the membrane is not needed, eq. 51) at fixed parameters (u, v), as sparse rows."""

    def __init__(self, d, u, v):
        membrane = d.patches.membrane
        ctrl, R, dR, _ = membrane.basis(u, v, nders=1)
        self.n = len(u)
        self.geometry = _rows(ctrl, [R, dR[:, :, 0], dR[:, :, 1]], membrane.n_ctrl)
        self.sides = {side: _face_rows(d.sides[side], u, v, w, d.n_dof) for side, w in (("in", 1.0), ("out", 0.0))}

    def geometry_at(self, membrane):
        """x, x_,u, x_,v (n, 3) of this membrane (the run's knots and weights, any control points)."""
        return np.split(self.geometry @ membrane.control_points.reshape(-1, 3), 3)

    def side(self, side, coefficients):
        """Phi and (Phi_,u, Phi_,v) (n, 2) of one side from the potential's control values."""
        c = np.column_stack([coefficients.real, coefficients.imag])
        f = self.sides[side] @ c
        f = (f[:, 0] + 1j * f[:, 1]).reshape(3, self.n)
        return f[0], f[1:].T


def trace_for(solution, uv) -> MembraneTrace:
    """The MembraneTrace of the solution's discretisation structure at uv, built on first use and kept."""
    op = solution.operator or operator_for(solution.discretisation)
    key = uv.tobytes()
    if key not in op.traces:
        while len(op.traces) >= TRACES_KEPT:
            op.traces.pop(next(iter(op.traces)))
        op.traces[key] = MembraneTrace(solution.discretisation, uv[:, 0], uv[:, 1])
    return op.traces[key]


def membrane_traction(solution, uv):
    """At the parameters uv (n, 2) of the membrane patch: dict of points (n, 3) um, outward unit normals, the jump
    Phi_out - Phi_in (n,) V, phi_in, phi_out, e_in, e_out (n, 3) V/um and the traction f_gamma (n, 3) Pa."""
    uv = np.ascontiguousarray(np.atleast_2d(np.asarray(uv, float)))
    trace = trace_for(solution, uv)
    x, xu, xv = trace.geometry_at(solution.discretisation.patches.membrane)
    g = np.stack([xu, xv], axis=1)  # covariant base vectors g_alpha (n, 2, 3)
    normal = np.cross(xu, xv)
    area = np.linalg.norm(normal, axis=1)
    if np.any(area <= 1e-14 * np.max(area)):
        raise ValueError("membrane_traction: a point sits on the collapsed pole, where the surface has no normal")
    n = normal / area[:, None]
    contravariant = np.linalg.solve(np.einsum("nai,nbi->nab", g, g), g)  # g^alpha = g^{alpha beta} g_beta
    media = solution.media
    sides = {}
    for side in ("in", "out"):
        phi, dphi = trace.side(side, solution.coefficients)
        sides[side] = (phi, np.einsum("na,nai->ni", dphi, contravariant))  # eq. 50: R_I,alpha g^alpha Phi_I
    samples = maxwell.interface_samples(sides, n, media.membrane_admittance, media.sigma_in, media.sigma_out,
                                        media.eps_in, media.eps_out)
    return {"points": x, "normals": n, **samples}
