"""The shell alone under a frozen load pattern: does it pass a limit point? (issue 11, item 1)

    python docs/instability/fold.py RUN_DIR STATES.npz --out docs/instability

STATES.npz is written by analyse.py: per voltage V the converged state a_V and the consistent loads q_V of the last
field (a_V is an exact shell equilibrium under q_V). Under the dead load lambda q_V, the equilibrium path is followed
by controlling the pole's x displacement (the dimple's amplitude, the softest mode's main motion) and solving for
(a, lambda) with a bordered Newton: lambda(x_pole) then shows a limit point as a maximum (a snap-through of the
dimple under fixed loads, past which no nearby equilibrium exists), and K's lowest eigenvalue there is 0. A
monotonic lambda(x_pole) means the shell alone is stable along the path, however soft.
Writes OUT/fold.json, OUT/fold.png and OUT/mode_profile.png (the softest mode in (u, v), along the meridians,
and the cell's meridian sections).

The shell model is today's; STATES.npz comes from analyse.py, which needs the scheme before the soft-mode spring
(its header names the settings).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from coupling.materials import parameter_set
from coupling.model import energy_terms, membrane_patch
from shell_iga.model import ShellModel
from shell_iga.nurbs import points_and_normals


def pole_dof(model):
    """The reduced dof of the pole's x displacement and its weight (u_x(pole) = w a_k)."""
    row = model.T.getrow(0)
    return int(row.indices[0]), float(row.data[0])


def controlled_path(model, a, q, targets, k, w, tol=1e-9, max_iter=25, max_halvings=3):
    """Equilibria r(a, lam) = lam T^T q - T^T q_int(a) = 0 with the pole x displacement prescribed at each target
    (in order, each from the previous solution; a failed step is retried from the last solution with half the
    increment, at most max_halvings times): list of dicts with lam, mu1, mu2, pole x."""
    shell = model.with_load_pattern(q)
    f = shell.reduced_load
    n = model.n_dof
    free = np.setdiff1d(np.arange(n), [k])

    def solve(state, lam, target):
        state = state.copy()
        state[k] = target / w
        for _ in range(max_iter):
            r = shell.residual(state, lam)
            if not np.all(np.isfinite(r)):
                return None
            if np.linalg.norm(r) < tol * np.linalg.norm(f) * max(abs(lam), 1e-3):
                return state, lam
            Kd = shell.tangent(state, lam).toarray()
            A = np.zeros((n, n))  # unknowns (a_free, lam): d r = -K da + f dlam
            A[:, :n - 1] = -Kd[:, free]
            A[:, n - 1] = f
            try:
                step = np.linalg.solve(A, -r)
            except np.linalg.LinAlgError:  # singular bordered system: no solution through this pole position
                return None
            s = 1.0
            while s > 1e-3:
                trial = state.copy()
                trial[free] += s * step[:n - 1]
                if model.feasible(trial):
                    break
                s /= 2
            state, lam = trial, lam + s * step[n - 1]
        return None

    lam, state, path = 1.0, np.array(a), []
    u_last = w * a[k]
    for target in targets:
        result, halvings, goal = None, 0, target
        while True:
            result = solve(state, lam, goal)
            if result is not None:
                state, lam = result
                u_last = goal
                if goal == target:
                    break
                goal = target  # the intermediate point worked: try the target again from it
                continue
            if halvings == max_halvings:
                break
            halvings += 1
            goal = 0.5 * (u_last + goal)
        if result is None or u_last != target:
            path.append({"pole_u_um": float(target), "converged": False})
            break
        mu = np.linalg.eigvalsh(shell.tangent(state, lam).toarray())[:2]
        path.append({"pole_u_um": float(target), "pole_x_um": float(model.current_control_points(state)[0, 0]),
                     "lambda": float(lam), "mu1": float(mu[0]), "mu2": float(mu[1]), "converged": True})
    return path


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("states", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/instability"))
    parser.add_argument("--span", type=float, default=0.25, help="pole x range either side of the state, um")
    parser.add_argument("--points", type=int, default=13, help="controlled steps either side")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    scene = json.loads((args.run_dir / "results.json").read_text())["scene"]
    surface, _ = membrane_patch(scene)
    model = ShellModel(surface, parameter_set(scene["material"]), energy_terms(scene))
    k, w = pole_dof(model)
    states = np.load(args.states)
    voltages = sorted({name[2:] for name in states.files if name.startswith("a_")}, key=float)
    out = {}
    for v in voltages:
        a, q = states[f"a_{v}"], states[f"q_{v}"]
        u0 = w * a[k]
        up = controlled_path(model, a, q, u0 + np.linspace(0, args.span, args.points + 1)[1:], k, w)
        down = controlled_path(model, a, q, u0 - np.linspace(0, args.span, args.points + 1)[1:], k, w)
        mu = np.linalg.eigvalsh(model.with_load_pattern(q).tangent(a, 1.0).toarray())[:2]
        here = {"pole_u_um": float(u0), "pole_x_um": float(model.current_control_points(a)[0, 0]), "lambda": 1.0,
                "mu1": float(mu[0]), "mu2": float(mu[1]), "converged": True}
        path = [p for p in down[::-1] if p["converged"]] + [here] + [p for p in up if p["converged"]]
        lam = np.array([p["lambda"] for p in path])
        mu1 = np.array([p["mu1"] for p in path])
        i_max = int(np.argmax(lam))
        folds = [i for i in range(1, len(lam) - 1) if (lam[i] - lam[i - 1]) * (lam[i + 1] - lam[i]) < 0]
        out[v] = {"path": path, "lambda_max": float(lam.max()), "folds_at_pole_x": [path[i]["pole_x_um"] for i in folds],
                  "fold_lambdas": [float(lam[i]) for i in folds], "min_mu1": float(mu1.min()),
                  "min_mu1_pole_x": path[int(np.argmin(mu1))]["pole_x_um"],
                  "min_mu1_lambda": path[int(np.argmin(mu1))]["lambda"]}
        print(f"[{time.perf_counter() - t0:5.0f} s] V = {v}: lambda along x_pole: " + " ".join(
            f"{p['pole_x_um']:.3f}:{p['lambda']:.4f}/{p['mu1']:.2g}" for p in path), flush=True)
        print(f"   folds at {out[v]['folds_at_pole_x']} (lambda {out[v]['fold_lambdas']}); min mu1 "
              f"{out[v]['min_mu1']:.3g} at x_pole {out[v]['min_mu1_pole_x']:.3f}", flush=True)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "fold.json").write_text(json.dumps(out, indent=1))
    plot(args.out, out)
    plot_mode(args.out, model, states, voltages)


def _normal_component(model, a, vector, u, v):
    """Points of the surface at a and the normal component of the displacement field T vector there."""
    surface = model.current_surface(a)
    x, normal = points_and_normals(surface, u, v)
    ctrl, R = surface.basis(u, v, nders=0)[:2]
    d = np.einsum("na,nak->nk", R, model.displacement(vector).reshape(-1, 3)[ctrl])
    return x, np.sum(d * normal, axis=1)


def plot_mode(out_dir, model, states, voltages, show="1.7500"):
    """The softest mode of K at `show`: its normal component over the octant's (u, v) and along the meridian in
    the plane z = 0; the meridian sections of the cell at every voltage (the dimple overtaking the rim)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    show = show if f"a_{show}" in states.files else voltages[len(voltages) // 2]
    a = states[f"a_{show}"]
    w, V = np.linalg.eigh(model.tangent(a, 1.0).toarray())
    phi = V[:, 0] / model.displacement(V[:, 0]).reshape(-1, 3)[0, 0]  # +1 um at the pole
    n = 81
    t = np.linspace(0, 1, n)
    uu, vv = np.meshgrid(t, t, indexing="ij")
    x, wn = _normal_component(model, a, phi, uu.ravel(), vv.ravel())
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.3))
    m = ax[0].pcolormesh(t, t, wn.reshape(n, n).T, cmap="coolwarm", shading="auto",
                         vmin=-np.abs(wn).max(), vmax=np.abs(wn).max())
    fig.colorbar(m, ax=ax[0], label="normal displacement per um at the pole")
    ax[0].set_xlabel("u (0: pole = dimple centre, 1: rim)")
    ax[0].set_ylabel("v (0: plane z = 0, 1: plane y = 0, along the field)")
    ax[0].set_title(f"softest mode of K at {float(show):g} V (mu_1 = {w[0]:.2g}, rest 0.023)", fontsize=9)
    u_line = np.linspace(0, 1, 400)
    for v_line, style in ((0.0, "-"), (1.0, "--")):
        x_l, wn_l = _normal_component(model, a, phi, u_line, np.full_like(u_line, v_line))
        r = np.hypot(x_l[:, 1], x_l[:, 2])
        ax[1].plot(r, wn_l, style, label=f"meridian v = {v_line:g} ({'y' if v_line == 0 else 'z'} direction)")
    ax[1].axhline(0, color="k", lw=0.6)
    ax[1].set_xlabel("distance from the axis [um]")
    ax[1].set_ylabel("normal displacement per um at the pole")
    ax[1].set_title("softest mode along the meridians", fontsize=9)
    ax[1].legend(fontsize=7)
    X0 = model.current_control_points(np.zeros(model.n_dof))
    for v in voltages:
        for v_line, style in ((0.0, "-"), (1.0, "--")):
            x_l = model.current_surface(states[f"a_{v}"]).evaluate(u_line, np.full_like(u_line, v_line))
            r = np.hypot(x_l[:, 1], x_l[:, 2])
            ax[2].plot(r, x_l[:, 0], style, lw=1, label=f"{float(v):g} V" if v_line == 0 else None,
                       color=plt.cm.viridis(voltages.index(v) / max(len(voltages) - 1, 1)))
    x_l = model.current_surface(np.zeros(model.n_dof)).evaluate(u_line, np.zeros_like(u_line))
    ax[2].plot(np.hypot(x_l[:, 1], x_l[:, 2]), x_l[:, 0], color="0.6", lw=0.8, label="rest")
    ax[2].set_xlabel("distance from the axis [um] (solid: y, dashed: z meridian)")
    ax[2].set_ylabel("x (half thickness) [um]")
    ax[2].set_title("meridian sections: the dimple inflates past the rim", fontsize=9)
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "mode_profile.png", dpi=130)
    plt.close(fig)


def plot(out_dir, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for v, r in out.items():
        x = [p["pole_x_um"] for p in r["path"]]
        ax[0].plot(x, [p["lambda"] for p in r["path"]], "o-", ms=3, label=f"q frozen at {float(v):g} V")
        ax[1].plot(x, [p["mu1"] for p in r["path"]], "o-", ms=3, label=f"{float(v):g} V")
        here = next(p for p in r["path"] if p["lambda"] == 1.0)
        ax[0].plot(here["pole_x_um"], 1.0, "k*", ms=9)
        ax[1].plot(here["pole_x_um"], here["mu1"], "k*", ms=9)
    ax[0].set_xlabel("pole x [um] (dimple centre, prescribed)")
    ax[0].set_ylabel("load factor lambda on the frozen loads")
    ax[0].set_title("shell alone: equilibrium path (star: the coupled state)")
    ax[1].axhline(0, color="k", lw=0.7)
    ax[1].set_xlabel("pole x [um]")
    ax[1].set_ylabel("lowest eigenvalue of K (reduced)")
    ax[1].set_title("shell tangent's mu_1 along the path")
    ax[0].legend(fontsize=7)
    ax[0].set_xlim(0.85, 1.3)
    ax[0].set_ylim(0.8, 1.3)
    ax[1].set_xlim(0.85, 1.3)
    ax[1].set_ylim(-0.008, 0.03)
    fig.tight_layout()
    fig.savefig(out_dir / "fold.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
