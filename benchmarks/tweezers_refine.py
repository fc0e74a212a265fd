"""The default tweezers scene with only its resolution raised (issue 20): does every net reach 200 pN, and at what
wall time against the default's?

`.venv/bin/python -m benchmarks.tweezers_refine [--ctrl 16 20 24 32 40] [--set KEY=VALUE ...]` runs
`python -m coupling.run scenes/optical_tweezers.toml --set discretization.ctrl_per_dir=N` for each N, each preceded
by a run of the default net (the pair shares the machine's load), and writes benchmarks/out/tweezers_refine.json:
per net the status, the last load, the axial diameter, the process wall time and its ratio to the paired default's.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import OUT, ROOT, command_line, write_report
from coupling import api

SCENE = ROOT / "scenes" / "optical_tweezers.toml"


def one_run(overrides: list[str]) -> dict:
    with tempfile.TemporaryDirectory(prefix="tw_refine_") as tmp:
        t0 = time.perf_counter()
        done = api.launch(SCENE, Path(tmp) / "run", overrides, ranks=1)  # the process wall, imports included
        wall = time.perf_counter() - t0
        path = Path(tmp) / "run" / "results.json"
        results = json.loads(path.read_text()) if path.exists() else {}
    steps = results.get("steps", [])
    return {"overrides": overrides, "returncode": done.returncode, "wall_s": wall,
            "message": api.launch_failure(done),
            "last_load_pN": steps[-1]["load"] if steps else 0.0, "axial_um": steps[-1]["axial_um"] if steps else None,
            "n_dof": results.get("mechanics", {}).get("n_dof"),
            "newton_iterations": sum(s["newton_iterations"] for s in steps)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.tweezers_refine", description=__doc__.splitlines()[0])
    p.add_argument("--ctrl", type=int, nargs="+", default=[16, 20, 24, 32, 40])
    p.add_argument("--set", dest="overrides", action="append", default=[], help="scene override for every run")
    p.add_argument("--out", type=Path, default=OUT / "tweezers_refine.json")
    args = p.parse_args(argv)
    rows = []
    for n in args.ctrl:
        default = one_run(args.overrides)
        row = one_run(args.overrides + [f"discretization.ctrl_per_dir={n}"])
        row.update(ctrl_per_dir=n, default_wall_s=default["wall_s"], wall_ratio=row["wall_s"] / default["wall_s"],
                   load_average=os.getloadavg()[0])
        rows.append(row)
        print(f"[refine] n={n:3d} {row['last_load_pN']:6.1f} pN axial {row['axial_um']} wall {row['wall_s']:6.1f} s "
              f"(default {default['wall_s']:.1f} s, x{row['wall_ratio']:.1f}) load {row['load_average']:.1f} "
              f"{row['message']}", flush=True)
        write_report(args.out, {"runs": rows}, command_line("benchmarks.tweezers_refine", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
