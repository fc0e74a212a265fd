"""The tweezers study's nets with the glued contacts (issue 20): which of them reach 200 pN.

`.venv/bin/python -m benchmarks.tweezers_grid [--contacts rigid hinged] [--degrees 2 3 4 5] [--ctrl 7 10 14 20 28 40]
[--knots bead_axis] [--timeout 600] [--rerun-failed] [--checkout DIR] [--out PATH]` runs every (contact, knots,
degree, ctrl_per_dir) of the grid, one `python -m coupling.run scenes/optical_tweezers.toml` process at a time under
a wall-time limit (benchmarks.tweezers_convergence.run_scene), in the order given (contact, then degree, then net),
and rewrites the JSON after every run: per row the reached load, the axial and transverse diameters of the last
converged step, the Newton iterations of the converged steps, wall and CPU seconds (and each step's wall), unknowns
and the failure's last line. Rows already in --out are skipped (the grid resumes); --rerun-failed runs those that
did not reach 200 pN again, with --checkout on another clone's code (coupling.api.launch).

The grid is the tweezers study's (studies.refinement.tweezers_specs): p = 2..5 times 7, 10, 14, 20, 28, 40 control
points per direction. Its uniform and graded rows differ by grading_ratio only, which the glued contacts' own patch
(knots `bead_axis`: grade_toward = 'contact_knot', polar about the bead axis, docs/bead_contact.md section 2b) does
not read: there both are one net per (p, N). `uniform` and `graded` run the rigid contact (the hinged one exists on
the bead-axis patch only) on the study's x-polar patch itself, the traction rows' knots (grade_toward = 'z_tip',
ratio 1 or studies.refinement.GRADED's, graded only up to that path's finest net and where the fit check passes).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: before numpy loads OpenBLAS

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from benchmarks import OUT, command_line, write_report  # noqa: E402
from benchmarks.tweezers_convergence import run_scene  # noqa: E402

DEGREES = (2, 3, 4, 5)
CTRL = (7, 10, 14, 20, 28, 40)  # studies.refinement.tweezers_specs' sizes
KNOTS = ("bead_axis", "uniform", "graded")


def overrides(contact: str, knots: str, p: int, n: int) -> list[str] | None:
    """The scene keys of one row; None where the study has no such net (graded beyond its path or unfitted)."""
    from studies.refinement import GRADED, _fits, _shell

    common = [f"tweezers.contact='{contact}'", "output.surface_samples_per_element=0"]
    if knots == "bead_axis":
        return [f"discretization.degree={p}", f"discretization.ctrl_per_dir={n}",
                "discretization.grade_toward='contact_knot'"] + common
    ratio, finest = (1.0, max(CTRL)) if knots == "uniform" else GRADED[p]
    if n > finest or (knots == "graded" and not _fits(p, n, ratio)):
        return None
    return list(_shell(p, n, ratio)) + ["discretization.grade_toward='z_tip'"] + common


def one_row(contact: str, knots: str, p: int, n: int, timeout_s: float, checkout: Path | None = None) -> dict:
    row = {"contact": contact, "knots": knots, "degree": p, "ctrl_per_dir": n, "timeout_s": timeout_s,
           "load_average_before": list(os.getloadavg())}
    keys = overrides(contact, knots, p, n)
    row["overrides"] = keys
    run = run_scene(keys, timeout_s, prefix="tw_grid_", checkout=checkout)
    results = run.pop("results")
    row.update(run)
    steps = results.get("steps", [])
    last = steps[-1] if steps else {}
    row.update({"n_dof": results.get("mechanics", {}).get("n_dof"), "steps_done": len(steps),
                "reached_pN": last.get("load", 0.0), "axial_um": last.get("axial_um"),
                "transverse_um": last.get("transverse_um"),
                "newton_iterations": sum(s["newton_iterations"] for s in steps),
                # a step's wall includes its cut attempts, whose iterations the converged steps do not count
                "step_wall_s": [s.get("wall_s") for s in steps],
                "load_average_after": list(os.getloadavg())})
    row["status"] = "ok" if row["reached_pN"] == 200.0 and not row["message"] else "failed"
    return row


def key(row: dict) -> tuple:
    return row["contact"], row["knots"], row["degree"], row["ctrl_per_dir"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.tweezers_grid", description=__doc__.splitlines()[0])
    parser.add_argument("--contacts", nargs="+", choices=("rigid", "hinged"), default=["rigid", "hinged"])
    parser.add_argument("--degrees", type=int, nargs="+", choices=DEGREES, default=list(DEGREES))
    parser.add_argument("--ctrl", type=int, nargs="+", default=list(CTRL), help="control points per direction")
    parser.add_argument("--knots", nargs="+", choices=KNOTS, default=["bead_axis"])
    parser.add_argument("--timeout", type=float, default=600.0, help="wall-time limit per run [s]")
    parser.add_argument("--rerun-failed", action="store_true", help="run the rows of --out that failed again")
    parser.add_argument("--checkout", type=Path, default=None, help="another clone whose code runs")
    parser.add_argument("--out", type=Path, default=OUT / "tweezers_grid.json")
    args = parser.parse_args(argv)
    rows = json.loads(args.out.read_text())["runs"] if args.out.exists() else []
    for contact in args.contacts:
        for knots in args.knots:
            if contact == "hinged" and knots != "bead_axis":
                continue  # the hinge is the bead-axis patch's C0 knot line (coupling.scene refuses it elsewhere)
            for p in args.degrees:
                for n in args.ctrl:
                    old = [r for r in rows if key(r) == (contact, knots, p, n)]
                    if old and not (args.rerun_failed and old[0]["status"] != "ok"):
                        continue
                    if overrides(contact, knots, p, n) is None:
                        continue
                    row = one_row(contact, knots, p, n, args.timeout, args.checkout)
                    rows = [r for r in rows if key(r) != key(row)] + [row]
                    print(f"[grid] {contact:6s} {knots:9s} p={p} n={n:2d} {row['status']:6s} "
                          f"{row['reached_pN']:6.1f} pN axial {row['axial_um']} dof {row['n_dof']} "
                          f"newton {row['newton_iterations']} wall {row['wall_s']:6.1f} s cpu {row['cpu_s']:6.1f} s "
                          f"load {row['load_average_before'][0]:.2f} {row['message']}", flush=True)
                    write_report(args.out, {"runs": rows}, command_line("benchmarks.tweezers_grid", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
