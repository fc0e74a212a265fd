"""spectrum.png: the coupled state, the resting cell's force and tip potential, and the sphere check against log
frequency, with the relaxation frequencies of studies.spectrum.relaxations as vertical lines."""
from __future__ import annotations

import math
from pathlib import Path

MARKS = (("f_electrodes_Hz", "electrodes", ":"), ("f_membrane_Hz", "f_m", "--"),
         ("f_outside_Hz", "outside", "-."), ("f_maxwell_wagner_Hz", "MW", (0, (1, 3))))


def _series(rows, part, key):
    points = [(r["frequency_Hz"], r[key]) for r in rows if r["part"] == part and r["status"] == "ok"
              and isinstance(r[key], float) and math.isfinite(r[key])]
    return [p[0] for p in points], [p[1] for p in points]


def _marks(ax, scales):
    for key, name, style in MARKS:
        if key in scales:
            ax.axvline(scales[key], color="0.5", ls=style, lw=0.8)
            ax.text(scales[key], 1.0, name, transform=ax.get_xaxis_transform(), fontsize=7, ha="center",
                    va="bottom", color="0.4")


def plot_spectrum(path: Path, rows: list[dict], scales: dict, exact: tuple | None = None) -> None:
    """The six panels; `exact` is (frequencies, forces) of the exact sphere, drawn as a curve between the runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    (diam, index, force), (jump, sphere, error) = axes
    for key, name, style in (("axial_um", "axial", "o-"), ("transverse_um", "transverse", "s-"),
                             ("polar_um", "polar", "^-")):
        diam.plot(*_series(rows, "coupled", key), style, ms=4, label=name)
    diam.set_ylabel("diameter [µm]")
    index.plot(*_series(rows, "coupled", "deformation_index"), "o-", ms=4, color="C3")
    index.set_ylabel("deformation index (a - t) / (a + t)")
    for part, name, style in (("coupled", "coupled equilibrium", "o-"), ("field", "cell at rest", "s--")):
        force.plot(*_series(rows, part, "force_z_half_pN"), style, ms=4, label=name)
        jump.plot(*_series(rows, part, "tip_jump_V"), style, ms=4, label=name)
    force.axhline(0.0, color="k", lw=0.6)
    force.set_ylabel("half-cell z-force [pN]")
    jump.set_ylabel("|transmembrane potential| at the tip [V]")
    sphere.plot(*(exact or _series(rows, "sphere", "exact_force_z_half_pN")), "k-", lw=1, label="exact single shell")
    sphere.plot(*_series(rows, "sphere", "force_z_half_pN"), "o", ms=5, mfc="none", label="FEM, sphere scene")
    sphere.axhline(0.0, color="k", lw=0.6)
    sphere.set_ylabel("sphere half-cell z-force [pN] (1e5 V/m)")
    f, d = _series(rows, "sphere", "force_rel_diff")
    error.semilogy(f, [abs(v) * 100 for v in d], "o-", ms=4, label="|FEM / exact - 1|")
    f, t = _series(rows, "sphere", "traction_rel_l2")
    error.semilogy(f, [v * 100 for v in t], "s--", ms=4, label="traction rel. L2")
    error.set_ylabel("sphere: FEM against exact [%]")
    for ax in axes.ravel():
        ax.set_xscale("log")
        ax.set_xlabel("frequency [Hz]")
        ax.grid(alpha=0.3, which="both")
        _marks(ax, scales)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
