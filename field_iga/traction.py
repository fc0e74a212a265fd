"""Maxwell-stress traction (eqs. 45-51) on the membrane, at membrane parameters (u, v) directly.

Both patches have the membrane as a face with the membrane's own (u, v) (interior w = 1, fluid w = 0), so a shell
quadrature point is evaluated where it is: no point location, no candidate search. E_tau is the surface gradient
of each side's trace (eq. 50), E_n comes from the interface law (eq. 51); field_fem.maxwell (plain numpy) turns them
into <tau> (eq. 47) and f_gamma = [[<tau> n]] (eq. 45), so both methods share one implementation of those equations.
"""
import numpy as np

from field_fem import maxwell


def membrane_traction(solution, uv):
    """At the parameters uv (n, 2) of the membrane patch: dict of points (n, 3) um, outward unit normals, the jump
    Phi_out - Phi_in (n,) V, phi_in, phi_out, e_in, e_out (n, 3) V/um and the traction f_gamma (n, 3) Pa."""
    uv = np.atleast_2d(np.asarray(uv, float))
    u, v = uv[:, 0], uv[:, 1]
    membrane = solution.discretisation.patches.membrane
    x, xu, xv = membrane.derivatives(u, v)[:3]
    g = np.stack([xu, xv], axis=1)  # covariant base vectors g_alpha (n, 2, 3)
    normal = np.cross(xu, xv)
    area = np.linalg.norm(normal, axis=1)
    if np.any(area <= 1e-14 * np.max(area)):
        raise ValueError("membrane_traction: a point sits on the collapsed pole, where the surface has no normal")
    n = normal / area[:, None]
    contravariant = np.linalg.solve(np.einsum("nai,nbi->nab", g, g), g)  # g^alpha = g^{alpha beta} g_beta
    media = solution.media
    sides = {}
    for side, w in (("in", 1.0), ("out", 0.0)):
        phi, dphi = solution.values(side, u, v, np.full(len(u), w), gradient=True)
        sides[side] = (phi, np.einsum("na,nai->ni", dphi[:, :2], contravariant))  # eq. 50: R_I,alpha g^alpha Phi_I
    samples = maxwell.interface_samples(sides, n, media.membrane_admittance, media.sigma_in, media.sigma_out,
                                        media.eps_in, media.eps_out)
    return {"points": x, "normals": n, **samples}
