"""The shell alone under a frozen load pattern: does it pass a limit point? (issue 11, item 1)

    python docs/instability/fold.py RUN_DIR STATES.npz --out docs/instability

STATES.npz is written by analyse.py: per voltage V the converged state a_V and the consistent loads q_V of the last
field (a_V is an exact shell equilibrium under q_V). Under the dead load lambda q_V, the equilibrium path is followed
by controlling the pole's x displacement (the dimple's amplitude, the softest mode's main motion) and solving for
(a, lambda) with a bordered Newton: lambda(x_pole) then shows a limit point as a maximum (a snap-through of the
dimple under fixed loads, past which no nearby equilibrium exists), and K's lowest eigenvalue there is 0. A
monotonic lambda(x_pole) means the shell alone is stable along the path, however soft.
Writes OUT/fold.json and OUT/fold.png.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from coupling.materials import parameter_set
from coupling.mechanics import energy_terms, membrane_patch
from shell_iga.model import ShellModel


def pole_dof(model):
    """The reduced dof of the pole's x displacement and its weight (u_x(pole) = w a_k)."""
    row = model.T.getrow(0)
    return int(row.indices[0]), float(row.data[0])


def controlled_path(model, a, q, targets, k, w, tol=1e-9, max_iter=40):
    """Equilibria r(a, lam) = lam T^T q - T^T q_int(a) = 0 with the pole x displacement prescribed at each target
    (in order, each from the previous solution): list of dicts with lam, mu1, mu2, pole x."""
    shell = model.with_load_pattern(q)
    f = shell.reduced_load
    n = model.n_dof
    free = np.setdiff1d(np.arange(n), [k])
    lam, state, path = 1.0, np.array(a), []
    for target in targets:
        state = state.copy()
        state[k] = target / w
        ok = False
        for _ in range(max_iter):
            r = shell.residual(state, lam)
            if np.linalg.norm(r) < tol * np.linalg.norm(f) * max(lam, 1e-3):
                ok = True
                break
            Kd = shell.tangent(state, lam).toarray()
            # unknowns (a_free, lam): d r = -K da + f dlam
            A = np.zeros((n, n))
            A[:, :n - 1] = -Kd[:, free]
            A[:, n - 1] = f
            step = np.linalg.solve(A, -r)
            s = 1.0
            while s > 1e-3:
                trial = state.copy()
                trial[free] += s * step[:n - 1]
                if model.feasible(trial):
                    break
                s /= 2
            state, lam = trial, lam + s * step[n - 1]
        if not ok:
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
    fig.tight_layout()
    fig.savefig(out_dir / "fold.png", dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
