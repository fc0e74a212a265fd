"""Compare two electric runs on the membrane: `python -m studies.crosscheck A B [--out DIR] [--tolerance UM]`.

A and B are run folders (their last membrane_<step>.csv) or membrane CSV files of the documented format (README,
"Outputs": x_um, y_um, z_um, nx, ny, nz, jump_re_V, jump_im_V, fx_Pa, fy_Pa, fz_Pa, one row per membrane point of the
octant x, y, z >= 0), from either method or from another code. B is interpolated to A's points: the nearest B
samples are fitted linearly in A's tangent plane (the closest-point value on B's sampled surface). The relative L2
(over A's points, each weighted by its area) and max differences of the jump and the traction, the half-cell force of
each, a JSON file and a PNG map of the traction difference are written. A file with missing columns, NaN, or points
farther than --tolerance from the other surface is a one-line error and exit code 2.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from coupling.membrane_csv import COLUMNS
from coupling.membrane_norms import relative_l2
from coupling.run import INPUT_ERROR, _Parser

N_NEIGHBOURS = 6


class CrosscheckError(ValueError):
    """Bad input; the message is one line naming the file and the problem."""


def read_membrane(path: str | Path) -> dict:
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("membrane_*.csv"))
        if not files:
            raise CrosscheckError(f"{path}: no membrane_<step>.csv in this folder")
        path = files[-1]
    if not path.is_file():
        raise CrosscheckError(f"{path}: no such file")
    header = path.read_text().splitlines()[0].strip().split(",")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise CrosscheckError(f"{path}: missing columns {', '.join(missing)}")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as err:
        raise CrosscheckError(f"{path}: not a numeric table ({str(err).splitlines()[0]})") from None
    if table.shape[0] < N_NEIGHBOURS:
        raise CrosscheckError(f"{path}: {table.shape[0]} rows, need at least {N_NEIGHBOURS}")
    data = {c: table[:, header.index(c)] for c in COLUMNS}
    results = path.parent / "results.json"
    bad = [c for c in COLUMNS if not np.isfinite(data[c]).all()]
    if bad:
        raise CrosscheckError(f"{path}: NaN or infinite values in {', '.join(bad)}")
    x = np.stack([data[c] for c in COLUMNS[:3]], axis=1)
    n = np.stack([data[c] for c in COLUMNS[3:6]], axis=1)
    method = json.loads(results.read_text())["scene"].get("electric", {}).get("method") if results.exists() else None
    return {"path": str(path), "label": f"{path} ({method.upper() if method else 'a membrane file'})",
            "points": x, "normals": n / np.linalg.norm(n, axis=1)[:, None],
            "jump": data["jump_re_V"] + 1j * data["jump_im_V"], "traction": np.stack([data[c] for c in COLUMNS[8:]], 1)}


def sample_areas(points, normals, n_directions=400000):
    """Area of the membrane around each sample: the octant of directions seen from the cell centre is split among
    the samples (nearest direction, a Fibonacci grid of solid angle 4 pi / n each), and a solid angle dOmega seen at
    distance r through a surface of normal n covers r^2 dOmega / (n . r_hat)."""
    k = np.arange(n_directions) + 0.5
    z = 1.0 - 2.0 * k / n_directions
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    d = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z], axis=1)
    d = d[(d >= 0).all(axis=1)]
    r = np.linalg.norm(points, axis=1)
    owner = cKDTree(points / r[:, None]).query(d)[1]
    cos = np.maximum(np.einsum("ij,ij->i", normals, points / r[:, None]), 0.05)
    return np.bincount(owner, minlength=len(points)) * (4 * np.pi / n_directions) * r ** 2 / cos


def interpolate(source: dict, points, normals, tolerance):
    """source's jump and traction at points: linear least squares over the nearest samples in each point's tangent
    plane; a point farther than tolerance from source's surface (along source's normal) is refused."""
    dist, idx = cKDTree(source["points"]).query(points, k=N_NEIGHBOURS)
    nearest = idx[:, 0]
    off = np.abs(np.einsum("ij,ij->i", source["normals"][nearest], points - source["points"][nearest]))
    if off.max() > tolerance:
        i = int(np.argmax(off))
        raise CrosscheckError(f"{source['path']}: point {np.round(points[i], 4).tolist()} of the other run is "
                              f"{off[i]:.3g} um off this surface (tolerance {tolerance:g} um)")
    # tangent frame (e1, e2) at each point
    a = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(normals, a)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(normals, e1)
    rel = source["points"][idx] - points[:, None, :]  # (n, k, 3)
    V = np.concatenate([np.ones(idx.shape + (1,)), np.einsum("nki,ni->nk", rel, e1)[..., None],
                        np.einsum("nki,ni->nk", rel, e2)[..., None]], axis=2)
    values = np.concatenate([source["jump"][idx][..., None], source["traction"][idx].astype(complex)], axis=2)
    VtV = np.einsum("nka,nkb->nab", V, V) + 1e-12 * np.eye(3)
    c = np.linalg.solve(VtV, np.einsum("nka,nkc->nac", V, values))[:, 0]
    # where a point is one of source's samples, its value is taken as it is
    same = dist[:, 0] < 1e-9
    c[same] = values[same, 0]
    return c[:, 0], c[:, 1:].real


def compare(a: dict, b: dict, tolerance: float) -> dict:
    jump_b, traction_b = interpolate(b, a["points"], a["normals"], tolerance)
    w = sample_areas(a["points"], a["normals"])
    wb = sample_areas(b["points"], b["normals"])
    dj, df = a["jump"] - jump_b, a["traction"] - traction_b
    return {"A": a["path"], "B": b["path"], "labels": [a["label"], b["label"]],
            "n_points": [len(a["points"]), len(b["points"])],
            "jump_rel_l2": relative_l2(w, jump_b, a["jump"]),
            "jump_max_V": float(np.abs(dj).max()),
            "traction_rel_l2": relative_l2(w, traction_b, a["traction"]),
            "traction_max_Pa": float(np.linalg.norm(df, axis=1).max()),
            "force_z_half_pN": [4.0 * float(w @ a["traction"][:, 2]), 4.0 * float(wb @ b["traction"][:, 2])],
            "_difference": np.linalg.norm(df, axis=1)}


def plot_difference(path: Path, a: dict, difference, labels=("A", "B")) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    x = a["points"]
    for ax, (i, j), title in zip(axes, ((1, 2), (1, 0)), ("seen from +x (the disc's axis)", "seen from +z")):
        sc = ax.scatter(x[:, i], x[:, j], c=difference, s=4, cmap="viridis")
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " [um]")
        ax.set_ylabel("xyz"[j] + " [um]")
        ax.set_title(title)
    fig.colorbar(sc, ax=axes, label="|f_A - f_B| [Pa]")
    fig.suptitle(f"A: {labels[0]}\nB: {labels[1]}", fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = _Parser(prog="python -m studies.crosscheck", description=__doc__.splitlines()[0])
    parser.add_argument("A")
    parser.add_argument("B")
    parser.add_argument("--out", default=None, help="folder for crosscheck.json and crosscheck.png (default: A's)")
    parser.add_argument("--tolerance", type=float, default=0.02, help="largest distance off the other surface, um")
    args = parser.parse_args(argv)
    try:
        a, b = read_membrane(args.A), read_membrane(args.B)
        result = compare(a, b, args.tolerance)
    except CrosscheckError as err:
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    out = Path(args.out) if args.out else Path(a["path"]).parent
    out.mkdir(parents=True, exist_ok=True)
    plot_difference(out / "crosscheck.png", a, result.pop("_difference"), result["labels"])
    (out / "crosscheck.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"A: {a['label']}\nB: {b['label']}\n"
          f"jump: relative L2 {result['jump_rel_l2']:.3e}, max {result['jump_max_V']:.3e} V\n"
          f"traction: relative L2 {result['traction_rel_l2']:.3e}, max {result['traction_max_Pa']:.3e} Pa\n"
          f"half-cell F_z: A {result['force_z_half_pN'][0]:.5g} pN, B {result['force_z_half_pN'][1]:.5g} pN\n"
          f"-> {out / 'crosscheck.json'}, {out / 'crosscheck.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
