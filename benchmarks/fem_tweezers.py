"""Fig. 4 like for like: the tweezers axial diameter at 200 pN (set 1, D = 1.1 um, the paper's dead traction on the
contact) on the rotation-free triangle shell under h-refinement, beside IGA rows, against the IGA shell's converged
value on the same load model.

`nice -n 5 .venv/bin/python -m benchmarks.fem_tweezers [--levels 8 12 16 24 32 48 64 96 128] [--iga default uniform24]`
runs scenes/optical_tweezers.toml with discretization.method = "fem" at each fem_elements_per_edge n ((n+1)(n+2)/2
nodes) and the named IGA nets, each in its own `coupling.run` process (no surfaces written), and writes
benchmarks/out/fem_tweezers.json (and the plot fem_tweezers.png): every run (unknowns, nodes or control points, axial diameter, Newton iterations,
wall and CPU time), each run's error against IGA_CONVERGED, the FEM rates between consecutive levels (in
h ~ 1/n, i.e. in sqrt(nodes)), the least-squares rate of the finest levels, the Richardson fit of the FEM's own three
finest levels, and per method the cheapest run (CPU) within 1 %.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks import OUT, command_line, write_report  # noqa: E402
from benchmarks.tweezers_convergence import run_scene  # noqa: E402
from studies.extrapolation import extrapolate  # noqa: E402
from studies.refinement import FEM_LEVELS  # noqa: E402
from studies.refinement_summary import h_rates, tail_rate  # noqa: E402

IGA_CONVERGED = (17.081, 0.004)
"""um: the IGA shell's converged axial diameter at 200 pN on this load model and its spread (docs/graded_knots.md
section 1: the regular 16-step runs of p = 3, 4 on 16 to 24 graded spans). Finer IGA nets let the tip collapse and
have no limit on the dead traction; this is what the IGA side can converge to."""
IGA_NETS = {
    "default": ["discretization.degree=3", "discretization.ctrl_per_dir=10"],  # the scene: [32, 64] toward z_tip
    "uniform24": ["discretization.degree=3", "discretization.ctrl_per_dir=24", "discretization.grading_ratio=1"],
    "graded16": ["discretization.degree=3", "discretization.ctrl_per_dir=19", "discretization.grading_ratio=19.5",
                 "discretization.grading_ctrl=0"],  # the ratio is this net's own, not held at the scene's 10 x 10
}
TOLERANCE = 0.01


def _row(run: dict, **head) -> dict:
    results = run.pop("results")
    mech = results.get("mechanics", {})
    steps = results.get("steps", [])
    row = {**head, **run, "n_dof": mech.get("n_dof"), "n_nodes": mech.get("n_nodes", mech.get("n_ctrl")),
           "steps_done": len(steps), "newton_iterations": sum(s["newton_iterations"] for s in steps),
           "status": "ok" if steps and steps[-1]["load"] == 200.0 and not run["message"] else "failed"}
    if row["status"] == "ok":
        row.update({k: steps[-1][k] for k in ("axial_um", "transverse_um", "polar_um", "area_change",
                                               "volume_change")})
        row["error_vs_iga"] = row["axial_um"] / IGA_CONVERGED[0] - 1.0
    return row


def analyse(fem: list[dict], iga: list[dict]) -> dict:
    ok = sorted((r for r in fem if r["status"] == "ok"), key=lambda r: r["n"])
    n = np.array([r["n"] for r in ok], dtype=float)
    err = np.array([abs(r["axial_um"] - IGA_CONVERGED[0]) for r in ok])
    pairs = [{"n": [int(n[k]), int(n[k + 1])], "rate": rate} for k, rate in enumerate(h_rates(n, err))]
    tail = slice(max(len(ok) - 4, 0), None)
    fit_rate = tail_rate(n, err)

    def cheapest(rows):
        within = [r for r in rows if r["status"] == "ok" and abs(r["error_vs_iga"]) <= TOLERANCE]
        return min(within, key=lambda r: r["cpu_s"]) if within else None

    return {"reference_um": IGA_CONVERGED[0], "reference_spread_um": IGA_CONVERGED[1],
            "fem_rates_vs_iga": pairs, "fem_rate_finest_levels": fit_rate,
            "fem_finest_levels": [int(k) for k in n[tail]],
            "fem_richardson": asdict(extrapolate(n, [r["axial_um"] for r in ok])) if ok else None,
            "cheapest_within_1pc": {"fem": cheapest(fem), "iga": cheapest(iga)}}


def plot(report: dict, path: Path) -> None:
    """Fig. 4 like for like: axial diameter at 200 pN against sqrt(N) (nodes or control points of the octant)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    fem = [r for r in report["fem"] if r["status"] == "ok"]
    grading = {r.get("tip_grading", 1.0) for r in fem}
    label = "uniform" if grading == {1.0} else f"tip grading {', '.join(map(str, sorted(grading)))}"
    ax.plot([math.sqrt(r["n_nodes"]) for r in fem], [r["axial_um"] for r in fem], "o-", label=f"FEM (BST), {label}")
    for r in (r for r in report["iga"] if r["status"] == "ok"):
        ax.plot(math.sqrt(r["n_nodes"]), r["axial_um"], "s", label=f"IGA {r['net']}")
    ref, spread = report["reference_um"], report["reference_spread_um"]
    ax.axhspan(ref - spread, ref + spread, color="0.85", label=f"IGA converged {ref} +- {spread}")
    ax.axhspan(0.99 * ref, 1.01 * ref, color="0.95", zorder=0, label="+-1 %")
    ax.set_xlabel("sqrt(N): nodes (FEM) or control points (IGA) of the octant")
    ax.set_ylabel("axial diameter at 200 pN [um]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fem_tweezers", description=__doc__.splitlines()[0])
    p.add_argument("--levels", type=int, nargs="+", default=list(FEM_LEVELS))
    p.add_argument("--iga", nargs="*", default=list(IGA_NETS), choices=list(IGA_NETS))
    p.add_argument("--tip-grading", type=float, default=1.0, help="discretization.fem_tip_grading of the FEM rows")
    p.add_argument("--timeout", type=float, default=600.0, help="wall-time limit per run [s]")
    p.add_argument("--out", type=Path, default=OUT / "fem_tweezers.json")
    p.add_argument("--plot-only", action="store_true", help="redraw the PNG beside --out from its JSON")
    args = p.parse_args(argv)
    if args.plot_only:
        plot(json.loads(args.out.read_text()), args.out.with_suffix(".png"))
        return 0
    fem, iga = [], []

    def report():
        write_report(args.out, {"fem": fem, "iga": iga, **analyse(fem, iga)}, command_line("benchmarks.fem_tweezers",
                                                                                          argv))

    for name in args.iga:
        iga.append(_row(run_scene(IGA_NETS[name] + ["output.surface_samples_per_element=0"], args.timeout, "fem_tw_"),
                        method="iga", net=name, overrides=IGA_NETS[name]))
        r = iga[-1]
        print(f"[fem_tweezers] iga {name:9s} dofs {r['n_dof']} {r['status']} axial {r.get('axial_um', math.nan):.5f} "
              f"wall {r['wall_s']:6.1f} s cpu {r['cpu_s']:6.1f} s {r['message']}", flush=True)
        report()
    for n in args.levels:
        fem.append(_row(run_scene(["discretization.method=fem", f"discretization.fem_elements_per_edge={n}",
                                   f"discretization.fem_tip_grading={args.tip_grading!r}",
                                   "output.surface_samples_per_element=0"], args.timeout, "fem_tw_"),
                        method="fem", n=n, tip_grading=args.tip_grading))
        r = fem[-1]
        print(f"[fem_tweezers] fem n={n:3d} nodes {r['n_nodes']} dofs {r['n_dof']} {r['status']} axial "
              f"{r.get('axial_um', math.nan):.5f} wall {r['wall_s']:6.1f} s cpu {r['cpu_s']:6.1f} s {r['message']}",
              flush=True)
        report()
    result = analyse(fem, iga)
    plot(json.loads(args.out.read_text()), args.out.with_suffix(".png"))
    print(f"[fem_tweezers] rates {result['fem_rates_vs_iga']}; finest-level rate {result['fem_rate_finest_levels']}; "
          f"Richardson {result['fem_richardson']} -> {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
