"""The converged tweezers axial diameter at 200 pN (set 1, D = 1.1 um) from h-refinement of one graded knot family.

`.venv/bin/python -m benchmarks.tweezers_convergence [--degrees 2 3 4] [--levels 3] [--steps 16]` runs
scenes/optical_tweezers.toml on knots graded toward the bead, per degree on m0, 2 m0, 4 m0, ... knot spans per
direction (m = ctrl_per_dir - p; m0 = BASE_SPANS[p]), each level's knots the previous level's with every span split
in two geometrically (grading_ratio = nested_ratio(m)): the spline spaces are nested, the grading (the map from
uniform to graded knots) is fixed and h is halved everywhere. Each run is its own `python -m coupling.run`
process (no surfaces written), with a time limit. Writes benchmarks/out/tweezers_convergence.json: every run, and
per degree the Richardson fit of each three consecutive levels (studies.extrapolation.extrapolate, h = 1/m), the
measured rate against the degree's optimal one, and the value combined over the degrees.

`--fixed-ratio` keeps RATIO itself at every level instead (graded_breaks(2m, r) does not contain the breaks of
graded_breaks(m, r): the spaces are not nested); the study's graded paths (studies.refinement GRADED) refine
ctrl_per_dir 7, 10, 14, 20, 28 that way, h shrinking by a different factor at each step.

`--contact rigid` runs the glued rigid bead (tweezers.contact = 'rigid', shell_iga.bead) on the knots of
grade_toward = 'contact_edge' (shell_iga.nurbs.EdgeGrading, ratio EDGE_RATIO): one fixed map from uniform to graded
breaks, so m and 2m spans are nested at every degree; m0 = 8 spans for every degree. Writes
benchmarks/out/tweezers_convergence_rigid.json.

`--contact knot` runs the glued bead on the patch polar about the bead axis, whose contact edge is a C1 knot line
(grade_toward = 'contact_knot', shell_iga.bead_patch): m outer spans and m spans about z, ctrl_per_dir = p + m.
Writes benchmarks/out/tweezers_convergence_knot.json.

`--contact hinged` runs the same patch with the edge a C0 knot line (tweezers.contact = 'hinged'): the cap glued, the
membrane free to turn about the contact edge. Writes benchmarks/out/tweezers_convergence_hinged.json. Both knot-line
variants record the edge's smallest area ratio and its kink angle (shell_iga.bead.edge_measures) of the last state.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks import OUT, ROOT, command_line, write_report  # noqa: E402
from coupling import api  # noqa: E402
from studies.extrapolation import extrapolate  # noqa: E402

SCENE = ROOT / "scenes" / "optical_tweezers.toml"
# The coarsest level's ratio, for every degree: the study's graded paths use 16 at p = 3 and 4 (32 at p = 2, which
# coarse nets cannot carry: the Evans-Fung fit check of coupling.model refuses p = 2 below 16 spans at ratio 32).
RATIO = 16.0
# The coarsest level per degree: the fewest spans whose patch passes that fit check at RATIO (p = 2 needs 12).
BASE_SPANS = {2: 12, 3: 8, 4: 8, 5: 8}


# The rigid contact's grading: the pole span EDGE_RATIO times the contact zone's (measured at p = 3, 8 spans, against
# ratio 16 with margin 0.5 and 32 with margin 0.25: 13.551, 13.775, 13.777 um; 32 misses the Evans-Fung fit check)
EDGE_RATIO = 8.0


def nested_ratio(m: int, m0: int, ratio0: float = RATIO) -> float:
    """The grading ratio on m = m0 2^k spans whose breaks contain those of graded_breaks(m0, ratio0).

    A geometric sequence of 2m spans of common ratio sqrt(q) sums pairwise to the sequence of m spans of ratio q, so
    level k has the span ratio q0^(1 / 2^k), q0 = ratio0^(1 / (m0 - 1)), and the end-to-end ratio q^(m - 1)."""
    return ratio0 ** ((m - 1) * m0 / ((m0 - 1) * m))


def rigid_rate(p: int) -> dict:
    """The rate in h the glued contact's solution allows, whatever p: the strain jumps across the contact edge, a
    curve no knot line of the tensor-product net follows, so the displacement is H^(3/2 - eps) near it, its
    energy-norm error h^(1/2) and that of the energy functionals h^1; the axial diameter is 2 (z_tip + w), w the
    bead displacement, the work conjugate of F, one of them. The exact reduction's rigid band (at most p spans beyond
    the edge, shell_iga.bead) costs O(h) as well."""
    return {"energy_functional": 1, "point_value": 1}


def knot_rate(p: int) -> dict:
    """The rate the glued contact allows on the patch whose contact edge is a C1 knot line (grade_toward =
    'contact_knot', shell_iga.bead_patch): the solution is C1 but not C2 across the edge (H^(5/2 - eps), its
    curvature jumps) and smooth on either side up to it, and a C1 knot lets the splines follow that exactly, so each
    side is approximated at full order: the H^2 (bending energy) norm error h^(p - 1), that of the energy
    functionals, w among them, h^(2 (p - 1)), if the solution is regular at the edge. Measured, it is not: the
    membrane there collapses as the edge's spans shrink, and the rate is below 1 (docs/bead_contact.md)."""
    return {"energy_functional": 2 * (p - 1), "point_value": 2 * (p - 1)}


def hinged_rate(p: int) -> dict:
    """The rate the hinged contact allows (tweezers.contact = 'hinged', the edge a C0 knot line): outside the cap the
    membrane is a shell on a smooth domain with its edge held in place and free to turn (a simply supported edge;
    the symmetry planes are mirrors), smooth up to the edge, which the knot line follows, so w (the work conjugate
    of F) converges as the energy-norm error T h^(2p) + k_c h^(2p - 2): at 2p while the spans exceed the bending
    length sqrt(k_c / T) (0.06 to 0.12 um; the nets one can run), at 2 (p - 1) only once they are all below it. The
    reference fit does not lower it (measured: docs/bead_contact.md section 2d)."""
    return {"energy_functional": 2 * p, "point_value": 2 * p, "asymptotic": 2 * (p - 1)}


def optimal_rate(p: int) -> dict:
    """The rates in h that a smooth solution would give for degree p.

    The axial diameter is twice the z of the tip, a point value of the displacement, which converges as the
    displacement does in L-infinity: h^(p+1) (one order above the energy norm's h^p). Functionals of the energy's
    own kind (the bead work F u_z averaged over the contact, the compliance) superconverge as h^(2p); a point value
    reaches that only by accident. Measured, none comes near: the membrane at the tip is compressed and collapses,
    ever more sharply as the tip spans shrink (docs/graded_knots.md).
    """
    return {"point_value": p + 1, "energy_functional": 2 * p}


def run_scene(overrides: list[str], timeout_s: float, prefix: str = "tw_conv_", inspect=None,
              checkout: Path | None = None) -> dict:
    """The tweezers scene with these overrides in its own `coupling.run` process, with a time limit: its
    results.json ({} when none), the last line of its error output ("" on success), wall and CPU time, and
    inspect(run folder)'s entries (a dict) when given. checkout: another clone whose code runs (api.launch)."""
    row = {}
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        try:  # python -m coupling.run in a process of its own (api.launch, one rank: no mpirun)
            row["message"] = api.launch_failure(api.launch(SCENE, Path(tmp) / "run", overrides, ranks=1,
                                                           timeout_s=timeout_s, checkout=checkout))
        except subprocess.TimeoutExpired:
            row["message"] = f"timeout after {timeout_s:g} s"
        row["wall_s"] = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        row["cpu_s"] = usage.ru_utime + usage.ru_stime - usage0.ru_utime - usage0.ru_stime
        path = Path(tmp) / "run" / "results.json"
        row["results"] = json.loads(path.read_text()) if path.exists() else {}
        if inspect is not None and (Path(tmp) / "run" / "state.npz").exists():
            row.update(inspect(Path(tmp) / "run"))
    return row


def edge_inspector(overrides: list[str]):
    """inspect for run_scene: shell_iga.bead.edge_measures of the run's last state on the knot-line patch."""
    def inspect(folder: Path) -> dict:
        from coupling.mechanics import iga_tweezers_setup
        from coupling.scene import typed
        from shell_iga.bead import edge_measures
        from shell_iga.bead_patch import edge_knot

        scene = typed(api.load_scene(SCENE, overrides))
        model = iga_tweezers_setup(scene)[0]
        with np.load(folder / "state.npz") as data:
            a = data["a"]
        return edge_measures(model, a, edge_knot(scene.tweezers.contact_diameter_um, scene.geometry.radius_um))
    return inspect


def one_run(p: int, m: int, ratio: float, steps: int, timeout_s: float, contact: str = "traction") -> dict:
    """One graded run in its own process; the row records status, diameters, unknowns, Newton iterations, times."""
    n = p + m
    overrides = [f"discretization.degree={p}", f"discretization.ctrl_per_dir={n}",
                 f"discretization.grading_ratio={ratio!r}", f"tweezers.steps={steps}",
                 "output.surface_samples_per_element=0", f"tweezers.contact='{'rigid' if contact == 'knot' else contact}'",
                 "discretization.grading_ctrl=0"]  # the ratio is this net's own: the levels are nested
    if contact == "rigid":
        overrides += ["discretization.grade_toward='contact_edge'"]
    knot_line = contact in ("knot", "hinged")  # the glued bead on the patch about the bead axis
    if knot_line:
        overrides += ["discretization.grade_toward='contact_knot'"]
    row = {"degree": p, "spans": m, "ctrl_per_dir": n, "grading_ratio": ratio, "steps": steps, "status": "failed"}
    run = run_scene(overrides, timeout_s, inspect=edge_inspector(overrides) if knot_line else None)
    results = run.pop("results")
    row.update(run)
    steps_done = results.get("steps", [])
    row.update({"n_dof": results.get("mechanics", {}).get("n_dof"), "steps_done": len(steps_done),
                "newton_iterations": sum(s["newton_iterations"] for s in steps_done),
                "fit_error_um": results.get("mechanics", {}).get("fit_error_um"),
                "last_load_pN": steps_done[-1]["load"] if steps_done else 0.0})
    if steps_done and steps_done[-1]["load"] == 200.0 and not row["message"]:
        row.update(status="ok", **{k: steps_done[-1][k] for k in ("axial_um", "transverse_um", "polar_um",
                                                                  "bead_displacement_um") if k in steps_done[-1]})
    return row


def analyse(runs: list[dict], rate=optimal_rate) -> dict:
    """Per degree: Richardson over each three consecutive levels (h = 1/spans) of the successful runs, the rate
    against the optimal one; then, when at least two degrees have a fitted rate, the value over them (their mean,
    the uncertainty the larger of half the spread between degrees and the largest single estimated error)."""
    per_degree = {}
    for p in sorted({r["degree"] for r in runs}):
        ok = sorted((r for r in runs if r["degree"] == p and r["status"] == "ok"), key=lambda r: r["spans"])
        m, axial = [r["spans"] for r in ok], [r["axial_um"] for r in ok]
        triples = [asdict(extrapolate(m[k:k + 3], axial[k:k + 3])) for k in range(max(len(ok) - 2, 0))]
        per_degree[p] = {"spans": m, "axial_um": axial, "differences_um": np.diff(axial).tolist(),
                         "optimal_rate": rate(p), "fits": triples,
                         "finest": asdict(extrapolate(m, axial)) if ok else None}
    # the finest run of every degree, fitted or not: where no sequence has a rate, their spread is the evidence left
    finest_runs = {p: {"spans": d["spans"][-1], "axial_um": d["axial_um"][-1]} for p, d in per_degree.items()
                   if d["spans"]}
    finest = {p: d["finest"] for p, d in per_degree.items()
              if d["finest"] is not None and d["finest"]["rate"] is not None}
    if len(finest) < 2:  # one degree's extrapolation, unchecked by another's, is no converged value
        return {"per_degree": per_degree, "finest_runs": finest_runs, "converged": None}
    values = np.array([f["value"] for f in finest.values()])
    errors = np.array([f["error"] for f in finest.values()])
    spread = float(values.max() - values.min())
    return {"per_degree": per_degree, "finest_runs": finest_runs,
            "converged": {"value_um": float(values.mean()), "uncertainty_um": max(spread / 2, float(errors.max())),
                          "spread_between_degrees_um": spread, "degrees": list(finest)}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.tweezers_convergence", description=__doc__.splitlines()[0])
    p.add_argument("--degrees", type=int, nargs="+", default=[2, 3, 4], choices=sorted(BASE_SPANS))
    p.add_argument("--levels", type=int, default=3, help="refinement levels per degree (spans doubled each)")
    p.add_argument("--fixed-ratio", action="store_true", help=f"ratio {RATIO:g} at every level (not nested)")
    p.add_argument("--steps", type=int, default=16, help="load steps to 200 pN")
    # p = 2, 50 x 50 and p = 4, 36 x 36 reach 150 and 137.5 pN in 28 s and 175 s of wall (at load 6), then Newton
    # cuts the next step for as long as it is let (4 minutes and more, measured): the limit is what they cost
    p.add_argument("--timeout", type=float, default=300.0, help="wall-time limit per run [s]")
    p.add_argument("--contact", choices=("traction", "rigid", "knot", "hinged"), default="traction",
                   help="knot: the rigid contact on the patch whose contact edge is a knot line (C1: clamped); "
                   "hinged: the same patch with a C0 edge (the membrane free to turn about it)")
    p.add_argument("--spans", type=int, nargs="+", help="rigid: these spans per direction instead of the levels "
                   "(every m is a level of the one EdgeGrading map)")
    p.add_argument("--out", type=Path, default=None, help="default benchmarks/out/tweezers_convergence[_rigid].json")
    p.add_argument("--keep", action="store_true", help="keep the runs already in --out and run only the others")
    args = p.parse_args(argv)
    rigid = args.contact in ("rigid", "knot", "hinged")
    if args.spans and not rigid:
        p.error("--spans needs --contact rigid (the traction's nested levels are m0 2^k)")
    args.levels = len(args.spans) if args.spans else args.levels
    args.out = args.out or OUT / ("tweezers_convergence.json" if not rigid else
                                  f"tweezers_convergence_{args.contact}.json")
    rate = {"knot": knot_rate, "hinged": hinged_rate}.get(args.contact, rigid_rate if rigid else optimal_rate)
    runs = json.loads(args.out.read_text())["runs"] if args.keep and args.out.exists() else []
    done = {(r["degree"], r["spans"]) for r in runs}
    for k in range(args.levels):  # coarse first: a timeout on a fine net still leaves the coarse levels
        for deg in args.degrees:
            m0 = 8 if rigid else BASE_SPANS[deg]
            spans = args.spans[k] if args.spans else m0 * 2 ** k
            ratio = (1.0 if args.contact in ("knot", "hinged") else EDGE_RATIO) if rigid else RATIO if args.fixed_ratio else \
                nested_ratio(spans, m0)  # contact_knot's knots are its own (not read)
            if (deg, spans) in done:
                continue
            runs.append(one_run(deg, spans, ratio, args.steps, args.timeout, args.contact))
            r = runs[-1]
            print(f"[convergence] p={deg} m={r['spans']:3d} n={r['ctrl_per_dir']:3d} ratio {ratio:7.4f} "
                  f"{r['status']:6s} axial {r.get('axial_um', math.nan):.5f} um  wall {r['wall_s']:6.1f} s  "
                  f"cpu {r['cpu_s']:6.1f} s  newton {r['newton_iterations']}  edge a/A {r.get('edge_min_area_ratio', math.nan):.3f} "
                  f"kink {r.get('edge_kink_deg', math.nan):.1f} deg  {r.get('message', '')}", flush=True)
            write_report(args.out, {"contact": args.contact, "nested": rigid or not args.fixed_ratio,
                                    "base_ratio": EDGE_RATIO if rigid else RATIO, "runs": runs, **analyse(runs, rate)},
                         command_line("benchmarks.tweezers_convergence", argv))
    result = analyse(runs, rate)
    for deg, d in result["per_degree"].items():
        rates = [f["rate"] for f in d["fits"]]
        print(f"[convergence] p={deg}: rates {rates} (allowed {d['optimal_rate']['point_value']}), "
              f"extrapolated {d['finest'] and d['finest']['value']}", flush=True)
    print(f"[convergence] converged: {result['converged']} -> {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
