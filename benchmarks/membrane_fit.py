"""The triangle shell's NURBS fit against the IGA field's own discretisation error (docs/fem_shell.md section 6.1).

`nice -n 5 .venv/bin/python -m benchmarks.membrane_fit RUN_FOLDER [--nets 9 10 11 12] [--out JSON]` takes the converged state of
a coupled run of scenes/electrodeformation_fem_shell_iga.toml (its state.npz and scene), and solves the IGA field
in-process on the nodes' fit at the scene's net (FIT_CONDITION's choice), on coarser fit nets (discretization.
ctrl_per_dir lowered: the largest net the fit may take), and on the scene's
net with the field one level finer (studies.table4's "fine" elements): per solve the net, its condition number, the
fit's largest node distance, the half-cell force and the centroid tractions' relative L2 difference from the
scene's, written to benchmarks/out/membrane_fit.json. The fit's error is below the field's when changing the net
moves the tractions less than refining the field.
"""
from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from coupling.fields.factory import make_field_solver
from coupling.scene import typed
from coupling.scheme import coupled_shell
from benchmarks import OUT, command_line, write_report
from studies.table4 import IGA_LEVELS

FIELD_KEYS = ("elements_uv", "elements_interior", "elements_offset", "elements_near", "elements_far")


def solve(resolved: dict, a: np.ndarray, load: float, net: int | None = None, finer: bool = False):
    """The field on the state a: the fit on at most `net` control points per direction (None: the scene's
    ctrl_per_dir; the net is the finest below it within FIT_CONDITION), the field at the scene's resolution or at
    studies.table4's fine level."""
    resolved = copy.deepcopy(resolved)
    if net is not None:
        resolved["discretization"]["ctrl_per_dir"] = net
    if finer:
        resolved["field_iga"].update(zip(FIELD_KEYS, IGA_LEVELS["fine"]))
    scene = typed(resolved)
    model = coupled_shell(scene)[0]
    solver = make_field_solver(scene, model.quad, MPI.COMM_SELF)
    field = solver.solve(model.current_surface(a), load)
    return field, solver.info(field)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("--nets", type=int, nargs="*", default=[9, 10, 11, 12])
    p.add_argument("--out", type=Path, default=OUT / "membrane_fit.json")
    args = p.parse_args(argv)
    results = json.loads((args.folder / "results.json").read_text())
    state = np.load(args.folder / "state.npz")
    a, load = state["a"], float(state["load"])
    resolved = results["scene"]
    base, info = solve(resolved, a, load)
    rows = []

    def row(name, field, info):
        t = np.linalg.norm(field.traction - base.traction, axis=1)
        w = base.area
        rows.append({"case": name, "net": info["membrane_fit_ctrl_per_dir"],
                     "condition": info["membrane_fit_condition"], "fit_um": info["membrane_fit_um"],
                     "field_n_dof": field.stats["n_dof"], "force_z_half_pN": field.force_z_half(),
                     "force_change": field.force_z_half() / base.force_z_half() - 1.0,
                     "traction_change": float(np.sqrt(w @ t ** 2 / (w @ np.linalg.norm(base.traction, axis=1) ** 2)))})
        print(" ".join(f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}" for k, v in rows[-1].items()))

    row("scene", base, info)
    for net in args.nets:
        row(f"net {net}", *solve(resolved, a, load, net))
    row("field fine", *solve(resolved, a, load, finer=True))
    write_report(args.out, {"folder": str(args.folder), "load": load, "rows": rows},
                 command_line("benchmarks.membrane_fit", argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
