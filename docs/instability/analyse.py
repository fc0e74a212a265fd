"""What is unstable between 1.6 and 1.9 V (issue 11, item 1): the shell, the coupling, or the map's noise.

    python docs/instability/analyse.py RUN_DIR --out docs/instability

RUN_DIR is a stopped coupled run of the default scene (e.g. `coupling.run --stop-after 13`, converged at 1.625 V):
its results.json gives the scene, its state.npz the reduced state a and the net the moving field mesh was made on.
On one rank, from that state, for each voltage of --voltages the existing fixed point (CoupledRun.advance, Aitken,
voltage cuts) is continued and at the converged state a* (an exact shell equilibrium under the loads q_j of the
last field) the script records:

* the lowest eigenvalues of the reduced shell tangent K = T^T K_int T (dense, rank-one volume term included) under
  the frozen load pattern q_j (with --sweep also Newton under lambda q_j up and down in lambda: snaps and
  hysteresis; docs/instability/fold.py follows the whole path of the shell alone under the frozen loads);
* the coupled map G (field on gamma, then shell equilibrium under its loads): J_G = K^-1 L with L = d(T^T q)/da
  the load's sensitivity to the net (field solve on the moved mesh, traction, consistent loads), by forward finite
  differences of step --fd-step um RMS; a small block Krylov space started from the two softest shell modes and
  the fixed point's last iterate difference gives Ritz values of J_G (the contraction factor of the plain
  iteration is the largest |lambda|);
* the Aitken history: lambda_implied = 1 - 1/omega (the scalar secant model Aitken fits) at every iteration;
* at --noise-at: the real map G (field, then the shell's Newton) at a* +- s u along the softest mode u for
  s = --amplitudes um RMS: how far the linearisation holds (secant eigenvalue against s, the pole's x);
* at --noise-at: the map's noise, traction and loads on nets moved by +-delta um RMS (random and along the
  softest mode), the odd part (linear response) and the even part (which for a smooth map is O(delta^2)), and how
  many side values changed their least-outside cell; the size of the jump a change of cell makes (best against
  second-best candidate); the net's wander that the noise produces through K^-1 (and (I - J_G)^-1 K^-1).

Writes OUT/instability.json, OUT/eigenvalues.png, OUT/softest_mode.png, OUT/noise.png.

Written for the scheme before the soft-mode spring (docs/instability.md), whose shell solve was the residual
homotopy that Recorder wraps; not re-run on today's scheme. RUN_DIR's scene needs that scheme's settings:
coupling.stabilisation = false, coupling.acceleration = "aitken", solver.fallback = "homotopy",
solver.max_iterations = 80 (benchmarks/coupled.py's `unstabilised` case). Even so, today's CoupledRun.shell_solve
tries Newton first and calls the homotopy only where Newton fails, so the Aitken history and the (a_j, G(a_j))
pairs hold those solves only: recording every shell solve would wrap CoupledRun.shell_solve instead.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

import coupling.scheme as electric
from coupling.scheme import FIELD_MESH_BASE, CoupledRun
from coupling.state import load_state, saved_array
from field_fem import _dolfinx, maxwell
from field_fem.potential import TAGS
from field_fem.side_evaluation import N_CANDIDATES, local_side_values
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.nurbs import points_and_normals
from shell_iga.newton import NewtonOptions, TangentSolver, solve_equilibrium

VOLTAGES = (1.625, 1.6875, 1.75, 1.8125, 1.875)
N_EIG = 6


class Recorder:
    """Wraps coupling.scheme.solve_with_homotopy to keep the fixed point's (a_j, G(a_j)) pairs."""

    def __init__(self):
        self.pairs = []
        self._solve = self.__wrapped__ = electric.solve_with_homotopy

    def __call__(self, problem, a0, load, options, max_cuts):
        a, info = self._solve(problem, a0, load, options, max_cuts)
        self.pairs.append((np.array(a0), np.array(a), bool(info.converged), problem.load_pattern.copy()))
        return a, info


class Analysis:
    def __init__(self, run_dir: Path, log=print):
        scene = json.loads((run_dir / "results.json").read_text())["scene"]
        self.run = run = CoupledRun(scene, MPI.COMM_WORLD)
        self.model = run.model
        self.log = log
        step, self.v0, self.a0 = load_state(run_dir, self.model.n_dof)
        run.field.restore_base(run.surface, saved_array(run_dir, FIELD_MESH_BASE))
        self.recorder = Recorder()
        electric.solve_with_homotopy = self.recorder
        self.n_field = 0
        self.K0 = self.model.tangent(np.zeros(self.model.n_dof), 0.0).toarray()
        self.mu_rest = np.linalg.eigvalsh(self.K0)[:N_EIG]

    # ---- basic maps --------------------------------------------------------------------------------------------
    def rms(self, da):
        """RMS over the control points of |T da| (um)."""
        d = self.model.displacement(da).reshape(-1, 3)
        return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))

    def field(self, a, voltage):
        self.n_field += 1
        return self.run.field.solve(self.model.current_surface(a), voltage)

    def loads(self, a, field):
        """Full consistent loads (3 n_ctrl,) of field's traction on the net a."""
        return self.run.shell_loads(a, field)

    def tangent(self, a):
        return self.model.tangent(a, 1.0)

    # ---- shell alone -------------------------------------------------------------------------------------------
    def shell_spectrum(self, a, k=N_EIG):
        D = self.tangent(a).toarray()
        w, V = np.linalg.eigh(D)
        return w[:k], V[:, :k], float(np.median(np.diag(D)))

    def shell_fold(self, a, q, factors=(0.9, 0.95, 1.0, 1.02, 1.04, 1.06, 1.08, 1.1, 1.15, 1.25, 1.5)):
        """Shell alone under lambda q (frozen pattern), lambda up through factors from a, then back down from the
        last state: K's two lowest eigenvalues and the pole's x along both sweeps. A limit point shows as mu1 -> 0,
        a snap (a jump of the pole between neighbouring lambdas) and, past a pair of folds, as hysteresis: two
        stable equilibria at the same lambda."""
        problem = self.model.with_load_pattern(q)
        options = NewtonOptions(residual_rtol=1e-8, increment_rtol=1e-8, max_iterations=60)
        sweeps, state = {}, np.array(a)
        for name, lams in (("up", factors), ("down", factors[::-1][1:])):
            path = []
            for lam in lams:
                trial, info = solve_equilibrium(problem, state, lam, options)
                if not info.converged:
                    path.append({"factor": lam, "converged": False, "reason": info.reason})
                    continue
                jump = self.rms(trial - state)
                state = trial
                mu = self.shell_spectrum(state, 2)[0]
                path.append({"factor": lam, "converged": True, "mu": mu.tolist(), "polar_um": self.model.diameters(
                    state).polar, "pole_x_um": float(self.model.current_control_points(state)[0, 0]),
                             "rms_from_start_um": self.rms(state - a), "rms_from_previous_um": jump})
            sweeps[name] = path
        return sweeps

    # ---- coupled map -------------------------------------------------------------------------------------------
    def jacobian(self, a, voltage, field0, seeds, n_products, h):
        """Ritz values of J_G = K^-1 L at a on the block Krylov space of seeds (forward differences, step h um
        RMS). Returns ritz values, the Ritz vectors' overlap with seeds[0], the basis, products and timings."""
        q0 = self.model.T_t @ self.loads(a, field0)
        solver = TangentSolver(self.tangent(a))
        S, W, queue = [], [], [np.asarray(s, float) for s in seeds]
        directional = []
        while len(S) < n_products and queue:
            v = queue.pop(0)
            for s in S:
                v = v - (s @ v) * s
            for s in S:
                v = v - (s @ v) * s
            if np.linalg.norm(v) < 1e-10:
                continue
            v = v / np.linalg.norm(v)
            step = h / self.rms(v)
            q = self.model.T_t @ self.loads(a + step * v, self.field(a + step * v, voltage))
            Lv = (q - q0) / step
            Jv = solver.solve(Lv)
            S.append(v)
            W.append(Jv)
            directional.append({"rayleigh": float(v @ Jv), "gain": float(np.linalg.norm(Jv)),
                                "load_change_rel": float(np.linalg.norm(q - q0) / np.linalg.norm(q0))})
            queue.append(Jv)
        S, W = np.array(S).T, np.array(W).T
        H = S.T @ W
        theta, Y = np.linalg.eig(H)
        order = np.argsort(-np.abs(theta))
        theta, Y = theta[order], Y[:, order]
        residuals = np.linalg.norm(W @ Y - (S @ Y) * theta, axis=0) / np.linalg.norm(S @ Y, axis=0)
        return {"ritz": theta, "residuals": residuals, "vectors": S @ Y, "directional": directional}

    def amplitude_scan(self, a, voltage, mode, amplitudes):
        """The real map G (field solve, then the shell's Newton as in fixed_point) at a +- s u, u the mode scaled to
        1 um RMS: the secant eigenvalue u.(G(a + s u) - G(a - s u)) / (2 s u.u) against s, and the pole's x."""
        u = mode / self.rms(mode)
        rows = []
        for s in amplitudes:
            out = {}
            for sign in (1, -1):
                trial = a + sign * s * u
                field = self.field(trial, voltage)
                problem = self.model.with_load_pattern(self.loads(trial, field))
                g, info = electric.solve_with_homotopy.__wrapped__(problem, trial, 1.0, self.run.options,
                                                                   self.run.max_cuts)
                out[sign] = (g, info.converged)
            secant = float(u @ (out[1][0] - out[-1][0]) / (2 * s * (u @ u)))
            pole = [float(self.model.current_control_points(out[k][0])[0, 0]) for k in (1, -1)]
            rows.append({"amplitude_um": s, "secant_lambda": secant, "pole_x_plus_um": pole[0],
                         "pole_x_minus_um": pole[1], "converged": bool(out[1][1] and out[-1][1])})
            self.log(f"  G along the softest mode, +-{s:g} um RMS: secant lambda {secant:.3f}; pole x "
                     f"{pole[0]:.3f} / {pole[1]:.3f}")
        return rows

    # ---- the map's noise ---------------------------------------------------------------------------------------
    def side_choice(self, field, a):
        """For both sides: the least-outside cell's centroid, the score gap to the runner-up, and the traction with
        each side's runner-up in place of its best cell (the jump a change of cell makes)."""
        solution = field.solution
        fm = solution.field_mesh
        s = current_state(self.model.quad, self.model.current_control_points(a))
        normals, _ = normal_and_area(s)
        points = s[:, 0]
        normals = normals / np.linalg.norm(normals, axis=1)[:, None]
        out = {}
        values = {}
        for side, u, region in (("in", solution.phi_in, "cell"), ("out", solution.phi_out, "fluid")):
            cells = _dolfinx.owned_cells_near(fm.cell_tags, fm.facet_tags, TAGS[region], TAGS["membrane"])
            distance, score, centroid, phi, grad = local_side_values(u, cells, points)
            rows = np.arange(len(points))[:, None]
            nearest = np.lexsort((centroid[..., 2], centroid[..., 1], centroid[..., 0], distance),
                                 axis=-1)[:, :N_CANDIDATES]
            score, centroid, phi, grad = (x[rows, nearest] for x in (score, centroid, phi, grad))
            score = np.where(np.isnan(score), -np.inf, score)
            rank = np.lexsort((centroid[..., 2], centroid[..., 1], centroid[..., 0], -score), axis=-1)
            best, second = rank[:, 0], rank[:, 1]
            r = rows[:, 0]
            values[side] = (phi[r, best], grad[r, best], phi[r, second], grad[r, second])
            out[side] = {"centroid": centroid[r, best], "score": score[r, best],
                         "gap": score[r, best] - score[r, second]}

        def traction(phi_in, g_in, phi_out, g_out):
            jump = phi_out - phi_in
            y = solution.membrane_admittance
            e_in = maxwell.side_field(g_in, normals, jump, y, solution.sigma_in)
            e_out = maxwell.side_field(g_out, normals, jump, y, solution.sigma_out)
            return maxwell.membrane_traction_density(maxwell.maxwell_stress(e_out, solution.eps_out),
                                                     maxwell.maxwell_stress(e_in, solution.eps_in), normals)

        pi, gi, pi2, gi2 = values["in"]
        po, go, po2, go2 = values["out"]
        f = traction(pi, gi, po, go)
        out["traction"] = f
        out["traction_alt_in"] = traction(pi2, gi2, po, go)
        out["traction_alt_out"] = traction(pi, gi, po2, go2)
        return out

    def noise(self, a, voltage, field0, mode, deltas, seed=11):
        rng = np.random.default_rng(seed)
        random = rng.standard_normal(self.model.n_dof)
        w = field0.area
        f0, q0 = field0.traction, self.loads(a, field0)
        choice0 = self.side_choice(field0, a)
        norm_f = np.sqrt(w @ np.sum(f0 ** 2, axis=1))
        rel_f = lambda d: float(np.sqrt(w @ np.sum(d ** 2, axis=1)) / norm_f)
        rows = []
        for name, direction in (("random", random), ("softest mode", mode)):
            unit = direction / self.rms(direction)
            for delta in deltas:
                plus, minus = [], []
                for sign, keep in ((1, plus), (-1, minus)):
                    trial = a + sign * delta * unit
                    field = self.field(trial, voltage)
                    choice = self.side_choice(field, trial)
                    switched = {side: int(np.sum(np.linalg.norm(choice[side]["centroid"] - choice0[side]["centroid"],
                                                                axis=1) > 1e-3)) for side in ("in", "out")}
                    keep.append((field.traction - f0, self.loads(trial, field) - q0, switched))
                (df_p, dq_p, sw_p), (df_m, dq_m, sw_m) = plus[0], minus[0]
                rows.append({"direction": name, "delta_um": delta,
                             "traction_rel_plus": rel_f(df_p), "traction_rel_minus": rel_f(df_m),
                             "traction_rel_odd": rel_f(0.5 * (df_p - df_m)),
                             "traction_rel_even": rel_f(0.5 * (df_p + df_m)),
                             "loads_rel_plus": float(np.linalg.norm(dq_p) / np.linalg.norm(q0)),
                             "loads_rel_odd": float(np.linalg.norm(0.5 * (dq_p - dq_m)) / np.linalg.norm(q0)),
                             "loads_rel_even": float(np.linalg.norm(0.5 * (dq_p + dq_m)) / np.linalg.norm(q0)),
                             "even_loads": (0.5 * (dq_p + dq_m)).tolist(),
                             "switched_plus": sw_p, "switched_minus": sw_m, "n_points": len(f0)})
                self.log(f"  noise {name:12s} delta {delta:.0e} um: traction rel +{rows[-1]['traction_rel_plus']:.2e}"
                         f" odd {rows[-1]['traction_rel_odd']:.2e} even {rows[-1]['traction_rel_even']:.2e}; loads "
                         f"odd {rows[-1]['loads_rel_odd']:.2e} even {rows[-1]['loads_rel_even']:.2e}; switched "
                         f"{sw_p} / {sw_m}")
        jumps = {}
        for side in ("in", "out"):
            d = choice0[f"traction_alt_{side}"] - choice0["traction"]
            point = np.linalg.norm(d, axis=1)
            gap = choice0[side]["gap"]
            close = gap < 0.01
            jumps[side] = {"rel_l2_all_switched": rel_f(d),
                           "rel_l2_close_ties": rel_f(d * close[:, None]),
                           "n_close_ties": int(close.sum()), "median_gap": float(np.median(gap)),
                           "median_point_jump_rel": float(np.median(point) / (norm_f / np.sqrt(w.sum()))),
                           "best_score_min": float(choice0[side]["score"].min()),
                           "n_outside": int(np.sum(choice0[side]["score"] < 0))}
        return rows, jumps


def normal_mode_grid(model, a, mode, n=41):
    """Normal component of the mode's displacement over the octant's (u, v) grid and the deformed points."""
    surface = model.current_surface(a)
    t = np.linspace(0, 1, n)
    u, v = (g.ravel() for g in np.meshgrid(t, t, indexing="ij"))
    x, normal = points_and_normals(surface, u, v)
    ctrl, R = surface.basis(u, v, nders=0)[:2]
    d = np.einsum("na,nak->nk", R, model.displacement(mode).reshape(-1, 3)[ctrl])
    return u.reshape(n, n), v.reshape(n, n), x.reshape(n, n, 3), np.sum(d * normal, axis=1).reshape(n, n), \
        d.reshape(n, n, 3)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/instability"))
    parser.add_argument("--voltages", default=",".join(str(v) for v in VOLTAGES))
    parser.add_argument("--products", type=int, default=6, help="finite-difference products of J_G per voltage")
    parser.add_argument("--fd-step", type=float, default=1e-4, help="um RMS")
    parser.add_argument("--noise-at", type=float, default=1.75)
    parser.add_argument("--deltas", default="1e-6,1e-5,1e-4")
    parser.add_argument("--sweep", action="store_true",
                        help="also sweep lambda q_frozen up and down at every voltage (fold.py does it better)")
    parser.add_argument("--amplitudes", default="0.001,0.01,0.03,0.1",
                        help="um RMS along the softest mode for the real map G at --noise-at ('' to skip)")
    parser.add_argument("--replot", action="store_true",
                        help="only redraw the figures from OUT/instability.json and OUT/states.npz")
    args = parser.parse_args(argv)
    if args.replot:
        return replot(args.run_dir, args.out, args.noise_at)
    if MPI.COMM_WORLD.size != 1:
        raise SystemExit("run on one rank")
    t_start = time.perf_counter()
    log = lambda s: print(f"[{time.perf_counter() - t_start:6.1f} s] {s}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    an = Analysis(args.run_dir, log)
    run, model = an.run, an.model
    run.log = lambda line: log(line.strip())
    log(f"state at {an.v0:g} V; rest-state lowest shell eigenvalues {an.mu_rest[:3]}")
    voltages = [float(x) for x in args.voltages.split(",")]
    deltas = [float(x) for x in args.deltas.split(",")]
    a, v = an.a0, an.v0
    records, modes, states = [], {}, {}
    for target in voltages:
        first = len(an.recorder.pairs)
        if target > v + 1e-12:
            a, field, work = run.advance(v, target, a)
        else:  # the saved state's voltage: one more fixed point on this rank gives its field and last loads
            fp = run.fixed_point(target, a)
            a, field, work = fp.a, fp.field, {"fixed_point_iterations": fp.iterations, "changes": fp.changes,
                                              "criterion": fp.reason or "control_net"}
        v = target
        pairs = an.recorder.pairs[first:]
        a_last, a_star, _, q_last = pairs[-1]
        # every shell solve of this step (cuts included): the pole of its start and result, and K's mu1 there
        iterates = [{"pole_x_in_um": float(model.current_control_points(p[0])[0, 0]),
                     "pole_x_out_um": float(model.current_control_points(p[1])[0, 0]),
                     "mu1_out": float(np.linalg.eigvalsh(an.tangent(p[1]).toarray())[0]), "converged": p[2]}
                    for p in pairs]
        log("  shell solves, pole x in -> out (mu1 out): " + "; ".join(
            f"{it['pole_x_in_um']:.3f}->{it['pole_x_out_um']:.3f} ({it['mu1_out']:.2g})" for it in iterates))
        assert np.allclose(a_star, a)
        # Aitken's scalar model: omega = 1 / (1 - lambda)
        implied = []
        for k in range(2, len(pairs) + 1):
            r_prev = pairs[k - 2][1] - pairs[k - 2][0]
            r = pairs[k - 1][1] - pairs[k - 1][0]
            # the secant on the last two iterates, without Aitken's omega: (r - r_prev) = (J - I)(a_k - a_{k-1})
            da = pairs[k - 1][0] - pairs[k - 2][0]
            if np.linalg.norm(da) > 0:
                implied.append(float(1.0 + (da @ (r - r_prev)) / (da @ da)))
        mu, V, median_diag = an.shell_spectrum(a)
        d = model.diameters(a)
        log(f"V = {v:.4f}: {len(pairs)} shell solves; lowest shell eigenvalues {np.array2string(mu, precision=4)}"
            f" (rest {an.mu_rest[0]:.4g}); polar {d.polar:.4f} um")
        field0 = an.field(a, v)
        seeds = [V[:, 0], pairs[-1][1] - pairs[-1][0] if len(pairs) > 1 else V[:, 1], V[:, 1]]
        jac = an.jacobian(a, v, field0, seeds, args.products, args.fd_step)
        ritz = jac["ritz"]
        overlap = np.abs(jac["vectors"][:, 0].conj() @ V[:, 0]) / np.linalg.norm(jac["vectors"][:, 0])
        log(f"  J_G Ritz values {np.array2string(ritz[:4], precision=3)} (residuals "
            f"{np.array2string(jac['residuals'][:4], precision=2)}); |<dominant, softest shell mode>| {overlap:.3f};"
            f" phi_1^T J phi_1 = {jac['directional'][0]['rayleigh']:.3f}")
        fold = an.shell_fold(a, q_last) if args.sweep else {}
        for name, path in (fold or {}).items():
            log(f"  shell alone under lambda q_frozen, {name}: " + "; ".join(
                f"{p['factor']:.2f}: " + (f"mu1 {p['mu'][0]:.3g} x_pole {p['pole_x_um']:.3f}" if p["converged"]
                                          else "Newton failed") for p in path))
        record = {"voltage": v, "fixed_point_iterations": work["fixed_point_iterations"],
                  "changes": work["changes"], "criterion": work["criterion"],
                  "shell_eigenvalues": mu.tolist(), "shell_eigenvalues_rel_rest": (mu / an.mu_rest[0]).tolist(),
                  "median_diagonal": median_diag, "polar_um": d.polar, "axial_um": d.axial,
                  "transverse_um": d.transverse, "force_z_half_pN": field0.force_z_half(),
                  "pole_x_um": float(model.current_control_points(a)[0, 0]),
                  "secant_lambda_history": implied, "iterates": iterates,
                  "ritz_real": ritz.real.tolist(), "ritz_imag": ritz.imag.tolist(),
                  "ritz_residuals": jac["residuals"].tolist(), "dominant_overlap_softest_mode": float(overlap),
                  "directional": jac["directional"], "shell_fold": fold,
                  "mode_rms_pole_fraction": None}
        # where the softest mode lives: share of its normal motion within the dimple (u < 0.35)
        uu, vv, x, wn, _ = normal_mode_grid(model, a, V[:, 0])
        record["mode_rms_pole_fraction"] = float(np.sum(wn[uu < 0.35] ** 2) / np.sum(wn ** 2))
        modes[v] = (a, V[:, 0], V[:, 1], jac["vectors"][:, 0].real)
        states[f"a_{v:.4f}"], states[f"q_{v:.4f}"] = a, q_last
        states[f"ritz_{v:.4f}"] = jac["vectors"][:, 0].real
        np.savez(args.out / "states.npz", **states)
        if abs(v - args.noise_at) < 1e-9:
            rows, jumps = an.noise(a, v, field0, V[:, 0], deltas)
            # the wander noise makes: K^-1 T^T (even part at the smallest delta), and through (I - J)^-1 along the mode
            solver = TangentSolver(an.tangent(a))
            wander = []
            for row in rows:
                da = solver.solve(model.T_t @ np.array(row.pop("even_loads")))
                wander.append(an.rms(da))
                row["shell_wander_um"] = wander[-1]
                row["shell_wander_along_mode"] = float(abs(V[:, 0] @ da) / np.linalg.norm(da))
            x_rms = float(np.sqrt(np.mean(np.sum(model.current_control_points(a) ** 2, axis=1))))
            record["noise"] = {"rows": rows, "cell_jumps": jumps, "net_rms_um": x_rms,
                               "tolerance_as_rms_um": run.tol * x_rms}
            log(f"  cell-switch jumps: {json.dumps(jumps)}")
            if args.amplitudes:
                record["amplitude_scan"] = an.amplitude_scan(a, v, V[:, 0],
                                                             [float(x) for x in args.amplitudes.split(",")])
        records.append(record)
        log(f"  {an.n_field} field solves so far")
        (args.out / "instability.json").write_text(json.dumps(
            {"run_dir": str(args.run_dir), "rest_shell_eigenvalues": an.mu_rest.tolist(), "fd_step_um": args.fd_step,
             "records": records, "wall_s": time.perf_counter() - t_start, "field_solves": an.n_field}, indent=1))
    plots(args.out, records, model, modes, args.noise_at)
    log(f"done: {an.n_field} field solves, {time.perf_counter() - t_start:.0f} s -> {args.out}")


def replot(run_dir, out, noise_at):
    from coupling.materials import parameter_set
    from coupling.model import energy_terms, membrane_patch
    from shell_iga.model import ShellModel
    scene = json.loads((run_dir / "results.json").read_text())["scene"]
    model = ShellModel(membrane_patch(scene)[0], parameter_set(scene["material"]), energy_terms(scene))
    records = json.loads((out / "instability.json").read_text())["records"]
    states = np.load(out / "states.npz")
    modes = {}
    for r in records:
        key = f"{r['voltage']:.4f}"
        if abs(r["voltage"] - noise_at) > 1e-9 and r is not records[len(records) // 2]:
            continue
        a = states[f"a_{key}"]
        V = np.linalg.eigh(model.tangent(a, 1.0).toarray())[1]
        modes[r["voltage"]] = (a, V[:, 0], V[:, 1], states[f"ritz_{key}"] if f"ritz_{key}" in states.files else None)
    plots(out, records, model, modes, noise_at)


def plots(out, records, model, modes, noise_at):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    V = [r["voltage"] for r in records]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    mu = np.array([r["shell_eigenvalues_rel_rest"] for r in records])
    for k in range(min(4, mu.shape[1])):
        ax[0].plot(V, mu[:, k], "o-", label=f"mu_{k + 1}")
    ax[0].axhline(0, color="k", lw=0.7)
    ax[0].set_xlabel("voltage [V]")
    ax[0].set_ylabel("shell tangent eigenvalue / rest-state mu_1")
    ax[0].set_title("reduced shell tangent, frozen loads")
    ax[0].legend()
    for k in range(3):
        vals = [abs(complex(r["ritz_real"][k], r["ritz_imag"][k])) if k < len(r["ritz_real"]) else np.nan
                for r in records]
        re = [r["ritz_real"][k] if k < len(r["ritz_real"]) else np.nan for r in records]
        ax[1].plot(V, vals, "o-", label=f"|lambda_{k + 1}(J_G)|")
        ax[1].plot(V, re, "x--", color=ax[1].lines[-1].get_color(), alpha=0.6, label=f"Re lambda_{k + 1}")
    ax[1].axhline(1, color="k", lw=0.7)
    ax[1].axhline(-1, color="k", lw=0.7, ls=":")
    ax[1].set_xlabel("voltage [V]")
    ax[1].set_ylabel("Ritz value")
    ax[1].set_title("fixed-point map Jacobian J_G = K^-1 dq/da")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "eigenvalues.png", dpi=130)
    plt.close(fig)

    v_show = noise_at if noise_at in modes else sorted(modes)[len(modes) // 2]
    a, m1, m2, dom = modes[v_show]
    fig = plt.figure(figsize=(13, 4.2))
    panels = [(m1, "softest shell mode"), (m2, "2nd shell mode")]
    panels += [] if dom is None else [(dom, "dominant J_G Ritz vector")]
    for i, (vec, title) in enumerate(panels):
        uu, vv, x, wn, d = normal_mode_grid(model, a, vec)
        wn = wn / np.abs(wn).max()
        axi = fig.add_subplot(1, 3, i + 1, projection="3d")
        sc = axi.scatter(x[..., 0].ravel(), x[..., 1].ravel(), x[..., 2].ravel(), c=wn.ravel(), cmap="coolwarm",
                         s=6, vmin=-1, vmax=1)
        axi.set_xlabel("x (axis)")
        axi.set_ylabel("y")
        axi.set_zlabel("z (field)")
        axi.set_title(f"{title} at {v_show:g} V\nnormal component (scaled)", fontsize=9)
        axi.view_init(elev=20, azim=35)
    fig.colorbar(sc, ax=fig.axes, shrink=0.6)
    fig.savefig(out / "softest_mode.png", dpi=130)
    plt.close(fig)

    rec = next((r for r in records if "noise" in r), None)
    if rec is None:
        return
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for name, marker in (("random", "o"), ("softest mode", "s")):
        rows = [r for r in rec["noise"]["rows"] if r["direction"] == name]
        d = np.array([r["delta_um"] for r in rows])
        for key, ls in (("traction_rel_odd", "-"), ("traction_rel_even", "--"), ("loads_rel_even", ":")):
            ax.loglog(d, [r[key] for r in rows], marker=marker, ls=ls, label=f"{name}: {key.replace('_rel', '')}")
        odd = rows[0]["traction_rel_odd"]  # the smallest move: no cell has switched
        ax.loglog(d, odd * d / d[0], color="gray", lw=0.6)
    ax.set_xlabel("net perturbation delta [um RMS]")
    ax.set_ylabel("relative L2 change")
    ax.set_title(f"map noise at {rec['voltage']:g} V (grey: linear prediction from 1e-6 um)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "noise.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
