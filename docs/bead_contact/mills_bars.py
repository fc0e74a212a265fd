"""How many of Mills et al.'s 24 scatter bars (12 forces, axial and transverse) a fitted tweezers curve crosses, and
its rms misfit per diameter. `python docs/bead_contact/mills_bars.py DIR [DIR ...]`: studies.fit --out folders,
whose best run (least cost) is taken, or coupling.run --out folders (one run at its own material, e.g. set 1);
the run is interpolated at the data's loads by a cubic spline, as the fit does."""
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
        if (Path(folder) / "fit.json").exists():
            fit = json.loads((Path(folder) / "fit.json").read_text())
            best = min(fit["model_runs"], key=lambda r: r["cost"])
            run, line = Path(best["folder"]), [f"{folder}: mu0 {fit['shear_modulus_uN_per_m']:.3f} "
                                               f"{fit['interval_uN_per_m']}"]
        else:
            run, line = Path(folder), [f"{folder}"]
        model = read(run / "history.csv", ("load", "axial_um", "transverse_um"))
        for d in ("axial", "transverse"):
            curve = CubicSpline(model["load"], model[f"{d}_um"])(data["load"])
            inside = (data[f"{d}_lo_um"] <= curve) & (curve <= data[f"{d}_hi_um"])
            rms = float(np.sqrt(np.mean((curve - data[f"{d}_um"]) ** 2)))
            line.append(f"{d}: {int(inside.sum())}/{inside.size} bars, rms {rms:.3f} um")
        print("; ".join(line))


if __name__ == "__main__":
    main(sys.argv[1:])
