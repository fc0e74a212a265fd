"""The glued bead's load path near its limit point (issue 20, docs/bead_contact.md section 2f).

`.venv/bin/python -m benchmarks.bead_fold P N [--contact rigid] [--start 62.5] [--steps 1.25 0.1 0.004]
[--to 76] [--max-iterations 12]` follows the scene's load path (set 1, D = 1.1 um, grade_toward = 'contact_knot',
ctrl_per_dir = N, degree P) to --start pN with the scene's 12.5-pN targets, then on in targets --steps[0] apart;
when a target is not reached (a stall: an increment of --steps[0] / 2^max_cuts failed) it restarts from the last
converged state with the next, finer spacing. At every converged target it prints the tangent's four lowest
eigenvalues (shell_iga.newton.lowest_eigenpairs), whether banded Cholesky factorises it, the bead displacement w,
the smallest area ratio a/A on the edge zone (shell_iga.bead.edge_measures) and the largest link stretch over L_max.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks import ROOT  # noqa: E402
from coupling import api  # noqa: E402
from coupling.mechanics import iga_tweezers_setup  # noqa: E402
from coupling.model import newton_options  # noqa: E402
from coupling.scene import typed  # noqa: E402
from shell_iga.bead import edge_measures  # noqa: E402
from shell_iga.bead_patch import edge_knot  # noqa: E402
from shell_iga.newton import LoadStepError, TangentSolver, follow_load_path, lowest_eigenpairs  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bead_fold", description=__doc__.splitlines()[0])
    ap.add_argument("degree", type=int)
    ap.add_argument("ctrl_per_dir", type=int)
    ap.add_argument("--contact", default="rigid", choices=["rigid", "hinged"])
    ap.add_argument("--start", type=float, default=62.5)
    ap.add_argument("--steps", type=float, nargs="+", default=[1.25, 0.1, 0.004])
    ap.add_argument("--to", type=float, default=76.0)
    ap.add_argument("--max-iterations", type=int, default=12, help="Newton's per solve (the scene's 30 costs more)")
    args = ap.parse_args(argv)
    scene = typed(api.load_scene(ROOT / "scenes" / "optical_tweezers.toml", [
        f"discretization.degree={args.degree}", f"discretization.ctrl_per_dir={args.ctrl_per_dir}",
        "discretization.grade_toward='contact_knot'", f"tweezers.contact='{args.contact}'"]))
    model = iga_tweezers_setup(scene)[0]
    u_e = edge_knot(scene.tweezers.contact_diameter_um, scene.geometry.radius_um)
    options, max_cuts = newton_options(scene)
    t0 = time.perf_counter()

    def report(load, a, info):
        tangent = model.tangent(a, load)
        values = lowest_eigenpairs(tangent, k=4)[0]
        edge = edge_measures(model, a, u_e)
        stretch = model.shell.max_stretch_ratio(model.X + model.displacement(a))
        print(f"F {load:9.4f} pN  newton {info.iterations:2d}  {TangentSolver(tangent).method:8s} eigenvalues "
              f"{np.array2string(values, precision=5)}  w {model.bead_displacement(a):.6f} um  edge a/A "
              f"{edge['edge_min_area_ratio']:.4f}  link stretch {stretch:.4f}"
              f"  {time.perf_counter() - t0:6.1f} s", flush=True)

    coarse = [f for f in np.linspace(0.0, scene.tweezers.force_pN, scene.tweezers.steps + 1)[1:] if f <= args.start]
    load, a = 0.0, np.zeros(model.n_dof)
    for load, a, info in follow_load_path(model, a, coarse, options=options, max_cuts=max_cuts, predictor="tangent"):
        report(load, a, info)
    options = replace(options, max_iterations=args.max_iterations)
    for spacing in args.steps:
        targets = np.arange(load + spacing, args.to + 1e-9, spacing)
        try:
            for load, a, info in follow_load_path(model, a, targets, on_step=report, options=options, load0=load,
                                                  max_cuts=max_cuts, predictor="tangent",
                                                  min_step=spacing * 2.0 ** -max_cuts):
                pass
            break
        except LoadStepError as err:
            load, a = err.load, err.state
            print(f"stalled at {err.load:.6f} pN: {err}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
