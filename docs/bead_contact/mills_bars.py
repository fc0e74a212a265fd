"""How many of Mills et al.'s 24 scatter bars (12 forces, axial and transverse) a fitted tweezers curve crosses, and
its rms misfit per diameter. `python docs/bead_contact/mills_bars.py FIT_DIR [FIT_DIR ...]` (coupling.fit --out
folders); the best run of each fit (least cost) is interpolated at the data's loads by a cubic spline, as the fit
does."""
import csv
import json
import sys
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

ROOT = Path(__file__).resolve().parents[2]


def read(path, columns):
    with open(path) as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    return {k: np.array([float(r[k]) for r in rows]) for k in columns}


def main(folders):
    data = read(ROOT / "data" / "mills2004_tweezers.csv", ["load"] + [f"{d}_{e}um" for d in ("axial", "transverse")
                                                                     for e in ("", "lo_", "hi_")])
    for folder in folders:
        fit = json.loads((Path(folder) / "fit.json").read_text())
        best = min(fit["model_runs"], key=lambda r: r["cost"])
        model = read(Path(best["folder"]) / "history.csv", ("load", "axial_um", "transverse_um"))
        line = [f"{folder}: mu0 {fit['shear_modulus_uN_per_m']:.3f} {fit['interval_uN_per_m']}"]
        for d in ("axial", "transverse"):
            curve = CubicSpline(model["load"], model[f"{d}_um"])(data["load"])
            inside = (data[f"{d}_lo_um"] <= curve) & (curve <= data[f"{d}_hi_um"])
            rms = float(np.sqrt(np.mean((curve - data[f"{d}_um"]) ** 2)))
            line.append(f"{d}: {int(inside.sum())}/{inside.size} bars, rms {rms:.3f} um")
        print("; ".join(line))


if __name__ == "__main__":
    main(sys.argv[1:])
