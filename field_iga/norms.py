"""L2 norms of the potential against given functions: over a patch (Omega_1 or Omega_2) and of the jump on gamma."""
import numpy as np

from field_iga.assembly import inverse_3x3
from field_iga.quadrature import cell_batches, membrane_batches


def l2_error(solution, side, exact, n_gauss=None):
    """(||Phi_h - Phi||_L2, ||Phi||_L2) over the side's patch, with Phi = exact(points (n, 3))."""
    ps = solution.discretisation.sides[side]
    err = ref = 0.0
    for b in cell_batches(ps, n_gauss):
        dV = b.weight * np.abs(inverse_3x3(b.J)[0])
        phi_h = np.einsum("cga,ca->cg", b.N, solution.coefficients[b.dofs])
        phi = np.asarray(exact(b.X.reshape(-1, 3))).reshape(dV.shape)
        err += float(np.sum(dV * np.abs(phi_h - phi) ** 2))
        ref += float(np.sum(dV * np.abs(phi) ** 2))
    return np.sqrt(err), np.sqrt(ref)


def jump_l2_error(solution, exact_jump, n_gauss=None):
    """(||[[Phi_h]] - [[Phi]]||_L2(gamma), ||[[Phi]]||_L2(gamma)) with [[Phi]] = exact_jump(points)."""
    err = ref = 0.0
    for b_in, b_out, dA in membrane_batches(solution.discretisation, n_gauss):
        jump_h = (np.einsum("cga,ca->cg", b_out.N, solution.coefficients[b_out.dofs])
                  - np.einsum("cga,ca->cg", b_in.N, solution.coefficients[b_in.dofs]))
        jump = np.asarray(exact_jump(b_in.X.reshape(-1, 3))).reshape(dA.shape)
        err += float(np.sum(dA * np.abs(jump_h - jump) ** 2))
        ref += float(np.sum(dA * np.abs(jump) ** 2))
    return np.sqrt(err), np.sqrt(ref)
