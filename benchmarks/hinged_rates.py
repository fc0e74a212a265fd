"""The hinged contact's convergence, its error sources apart (issue 20, docs/bead_contact.md section 2d).

`.venv/bin/python -m benchmarks.hinged_rates P M [M ...] [--geom MG] [--tol T] [--steps S] [--gauss G]
[--samples N]` runs set 1, D = 1.1 um, 200 pN on the hinged bead-axis patch (tweezers.contact = 'hinged',
grade_toward = 'contact_knot') of degree P with M outer spans (ctrl_per_dir = P + M), in this process, and appends
one JSON line per run to benchmarks/out/hinged_rates.jsonl (axial diameter, bead displacement, fit error, Newton
iterations, wall and CPU time). The knobs are the candidate error sources: --geom MG fits the reference surface on
MG spans and then fits that surface into every net (all M multiples of MG contain its space, so the reference
geometry is one fixed surface and only the mechanics is refined); --tol Newton's residual and increment
tolerance (the scene's solver.tolerance, 1e-8); --steps the load steps; --gauss the Gauss points per direction
(p + 1); --samples the fit's Gauss samples per span (p + 2). Then
`.venv/bin/python -m benchmarks.hinged_rates --analyse` prints, per degree and geometry, the Richardson fit
(studies.extrapolation.extrapolate, h = 1 / M) of each three consecutive levels.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks import OUT, ROOT  # noqa: E402
from coupling import api  # noqa: E402
from coupling.materials import parameter_set  # noqa: E402
from coupling.model import energy_terms  # noqa: E402
from coupling.scene import typed  # noqa: E402
from shell_iga.bead import bead_axis_bead_model  # noqa: E402
from shell_iga.bead_patch import bead_axis_octant  # noqa: E402
from shell_iga.newton import NewtonOptions, follow_load_path  # noqa: E402
from studies.extrapolation import extrapolate  # noqa: E402

SCENE = ROOT / "scenes" / "optical_tweezers.toml"
REPORT = OUT / "hinged_rates.jsonl"


def one_run(p: int, m: int, geom: int | None = None, tol: float = 1e-8, steps: int = 16, gauss: int | None = None,
            samples: int | None = None) -> dict:
    """One hinged run to the scene's force; the row of the report."""
    scene = typed(api.load_scene(SCENE, ["tweezers.contact='hinged'", "discretization.grade_toward='contact_knot'"]))
    R, D = scene.geometry.radius_um, scene.tweezers.contact_diameter_um
    t0, c0 = time.perf_counter(), time.process_time()
    if geom is not None and m % geom:
        raise ValueError(f"--geom {geom}: M = {m} must be a multiple of it (the net must contain its space)")
    target = None if geom is None else bead_axis_octant(p, geom, geom, D, R=R, hinged=True, n_samples=samples)[0].evaluate
    surface, u_e, fit_error = bead_axis_octant(p, m, m, D, R=R, hinged=True, n_samples=samples, target=target)
    model = bead_axis_bead_model(surface, parameter_set(scene.material), energy_terms(scene), u_e, n_gauss=gauss)
    loads = np.linspace(0.0, scene.tweezers.force_pN, steps + 1)[1:]
    done = follow_load_path(model, np.zeros(model.n_dof), loads,
                            options=NewtonOptions(residual_rtol=tol, increment_rtol=tol, residual_atol=1e-13))
    a = done[-1][1]
    return {"degree": p, "spans": m, "geom_spans": geom, "tol": tol, "steps": steps, "gauss": gauss,
            "samples": samples, "axial_um": model.diameters(a).axial, "bead_displacement_um": model.bead_displacement(a),
            "fit_error_um": fit_error, "n_dof": model.n_dof, "newton": sum(info.iterations for _, _, info in done),
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "load_average": os.getloadavg()[0]}


def analyse(rows: list[dict]) -> dict:
    """Per (degree, geometry) on the default knobs: the Richardson fit of each three consecutive levels."""
    out = {}
    default = [r for r in rows if r["tol"] == 1e-8 and r["steps"] == 16 and r["gauss"] is None and r["samples"] is None
               and not r.get("perturb_um")]
    for key in sorted({(r["degree"], r["geom_spans"] or 0) for r in default}):
        runs = {r["spans"]: r["axial_um"] for r in default if (r["degree"], r["geom_spans"] or 0) == key}
        m = sorted(runs)
        out[f"p={key[0]} geom={key[1] or 'refit'}"] = {
            "spans": m, "axial_um": [runs[k] for k in m],
            "fits": [asdict(extrapolate(m[k:k + 3], [runs[j] for j in m[k:k + 3]])) for k in range(len(m) - 2)]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.hinged_rates", description=__doc__.splitlines()[0])
    ap.add_argument("degree", type=int, nargs="?")
    ap.add_argument("spans", type=int, nargs="*")
    ap.add_argument("--geom", type=int, default=None, help="fit the reference on these spans, then hold it")
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--steps", type=int, default=16)
    ap.add_argument("--gauss", type=int, default=None)
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--out", default=str(REPORT))
    ap.add_argument("--analyse", action="store_true", help="print the fits of the report's runs")
    args = ap.parse_args(argv)
    if args.analyse:
        rows = [json.loads(line) for line in open(args.out)]
        print(json.dumps(analyse(rows), indent=1))
        return 0
    if args.degree is None or not args.spans:
        ap.error("give P and at least one M (or --analyse)")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    for m in args.spans:
        row = one_run(args.degree, m, args.geom, args.tol, args.steps, args.gauss, args.samples)
        print(json.dumps(row), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
