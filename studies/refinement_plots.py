"""PNG plots of the refinement studies: convergence (the paper's Figs. 4 and 8), error against time, Fig. 6."""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend choice)

from coupling.mechanics import PAPER_AXIAL_200PN  # noqa: E402
from studies.refinement_summary import FEM_PATH, LEVELS, is_fem, level_of, refinement_path  # noqa: E402

PAPER_AXIAL_2V = 12.05  # um, Sec. 5.2


def _ok(rows, study):
    return [r for r in rows if r["study"] == study and r["status"] == "ok" and math.isfinite(r["axial_um"])]


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def tweezers_plots(rows: list[dict], summary: dict, folder: Path) -> list[str]:
    """Axial diameter at the final force against sqrt(N) per degree (N: control points, or the FEM shell's nodes),
    and its error against wall time."""
    ok = _ok(rows, "tweezers")
    if not ok:
        return []
    paths = {path: sorted((r for r in ok if refinement_path(r) == path), key=level_of)
             for path in summary["fits"]}  # each a refinement path, coarse first
    style = {path: dict(color=f"C{g[0]['degree'] - 2}", ls="--" if "graded" in path else "-",
                        marker="s" if "graded" in path else "o", ms=4, label=path) for path, g in paths.items()}
    for path in (p for p in paths if p.startswith(FEM_PATH)):  # the FEM curve apart from the IGA degrees' colours
        style[path].update(color="k", marker="^", lw=1.8)
    ref = summary["reference"]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for path, g in paths.items():
        ax.plot([math.sqrt(r["n_ctrl"]) for r in g], [r["axial_um"] for r in g], **style[path])
    ax.axhline(PAPER_AXIAL_200PN, color="k", ls="--", lw=1, label=f"paper, converged {PAPER_AXIAL_200PN} µm")
    if ref:
        ax.axhline(ref["value"], color="tab:gray", ls=":", lw=1.2, label=f"ours, extrapolated {ref['value']:.4f} µm")
    ax.set_xlabel(r"$N^{1/2}$ (octant: IGA control points, FEM nodes)")
    ax.set_ylabel(f"axial diameter at {ok[0]['target_load']:g} pN [µm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    names = [_save(fig, folder / "tweezers_convergence.png")]
    if not ref:
        return names
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for path, g in paths.items():
        ax.loglog([r["wall_s"] for r in g], [max(summary["rel_errors"][r["label"]], 1e-12) for r in g], **style[path])
    for level in LEVELS:
        ax.axhline(level, color="k", ls=":", lw=0.8)
        ax.annotate(f"{100 * level:g} %", (1, level), xycoords=("axes fraction", "data"), ha="right", va="bottom",
                    fontsize=7)
    ax.axhline(ref["error"] / abs(ref["value"]), color="tab:red", ls="--", lw=0.8,
               label="estimated error of the reference")
    ax.set_xlabel("wall time of the run [s]")
    ax.set_ylabel("relative error of the axial diameter")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return names + [_save(fig, folder / "tweezers_cost.png")]


def sets_plot(rows: list[dict], folder: Path) -> list[str]:
    """Fig. 6: axial, transverse and polar diameters against force for parameter sets 1-4."""
    ok = sorted(_ok(rows, "sets"), key=lambda r: r["parameter_set"])
    # the load paths are in the runs' folders, which a study copied elsewhere (docs/study) does not carry: a report
    # rebuilt there keeps the figure drawn when they existed
    if not ok or not all((Path(r["folder"]) / "results.json").exists() for r in ok):
        return []
    fig, ax = plt.subplots(figsize=(6, 4.6))
    for k, r in enumerate(ok):
        steps = json.loads((Path(r["folder"]) / "results.json").read_text())["steps"]
        load = [s["load"] for s in steps]
        for key, style in (("axial_um", "-"), ("transverse_um", "--"), ("polar_um", ":")):
            ax.plot(load, [s[key] for s in steps], style, color=f"C{k}",
                    label=f"{r['parameter_set']} {key.split('_')[0]}")
    ax.set_xlabel("bead force F [pN]")
    ax.set_ylabel("diameter [µm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return [_save(fig, folder / "sets_diameters.png")]


def electro_plots(rows: list[dict], summary: dict, folder: Path) -> list[str]:
    """Axial diameter at the final voltage against sqrt(N_ctrl) and against wall time; the time split per run."""
    ok = sorted(_ok(rows, "electro"), key=lambda r: r["wall_s"])
    if not ok:
        return []
    ref = summary["reference"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    iga = [r for r in ok if not is_fem(r)]
    configs = sorted({(r["degree"], r["element"], r["membrane_size_um"]) for r in iga})
    curves = [(f"p = {p}, {element}, h = {h:g} µm", dict(marker="o", color=f"C{k}"),
               sorted((r for r in iga if (r["degree"], r["element"], r["membrane_size_um"]) == (p, element, h)),
                      key=lambda r: r["ctrl_per_dir"])) for k, (p, element, h) in enumerate(configs)]
    for element, h in sorted({(r["element"], r["membrane_size_um"]) for r in ok if is_fem(r)}):
        # the FEM shell's h-refinement (Fig. 8's other curve) apart from the IGA degrees' colours, as in Fig. 4
        curves.append((f"{FEM_PATH}, {element}, h = {h:g} µm", dict(marker="^", color="k", lw=1.8),
                       sorted((r for r in ok if is_fem(r) and (r["element"], r["membrane_size_um"]) == (element, h)),
                              key=level_of)))
    for label, style, g in curves:
        a1.plot([math.sqrt(r["n_ctrl"]) for r in g], [r["axial_um"] for r in g], ls="-", label=label, **style)
        a2.plot([r["wall_s"] for r in g], [r["axial_um"] for r in g], ls="", label=label, **style)
    for ax in (a1, a2):
        if ok[0]["target_load"] == 2.0:  # the paper's value is at 2 V only
            ax.axhline(PAPER_AXIAL_2V, color="k", ls="--", lw=1, label=f"paper {PAPER_AXIAL_2V} µm")
        ax.axhline(ref["value"], color="tab:gray", ls=":", lw=1.2, label=f"ours {ref['value']:.3f} µm")
        ax.grid(alpha=0.3)
        ax.set_ylabel(f"axial diameter at {ok[0]['target_load']:g} V [µm]")
    a1.set_xlabel(r"$N^{1/2}$ (octant: IGA control points, FEM nodes)")
    a2.set_xlabel("wall time [s] (mpirun -n 2)")
    a2.set_xscale("log")
    a1.legend(fontsize=7)
    names = [_save(fig, folder / "electro_convergence.png")]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(ok) + 2), 4.2))
    bottom = [0.0] * len(ok)
    for key, label in (("shell_s", "shell"), ("mesh_s", "field: mesh"), ("solve_s", "field: solve"),
                       ("traction_s", "field: traction")):
        values = [r[key] for r in ok]
        ax.bar(range(len(ok)), values, bottom=bottom, label=label)
        bottom = [b + v for b, v in zip(bottom, values)]
    ax.plot(range(len(ok)), [r["wall_s"] for r in ok], "k_", ms=20, label="wall (whole run)")
    ax.set_xticks(range(len(ok)), [r["label"] for r in ok], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("time [s]")
    ax.legend(fontsize=8)
    return names + [_save(fig, folder / "electro_timing.png")]


FIELD_TITLES = {"jump_error": "jump", "traction_error": "traction", "force_error": "half-cell z force"}


def field_plots(rows: list[dict], summary: dict, folder: Path) -> list[str]:
    """Per scene: the relative errors of the jump, the traction and the force against the field's unknowns (top)
    and the field solve's CPU time (bottom), one line per refinement path (IGA p = 2, 3, 4 solid; FEM dashed)."""
    from studies.refinement_field import path_of

    names = []
    for scene, s in summary.items():
        fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
        for k, (path, entry) in enumerate(s["paths"].items()):
            g = [r for r in rows if r["label"] in entry["labels"] and r["label"] != s["reference"]]
            fem = g and g[0]["method"] == "fem"
            style = dict(color=f"C{k}", ls="--" if fem else "-", marker="s" if fem else "o", ms=4,
                         label=path_of(g[0]).split(" ", 1)[1] if g else path)
            for col, q in enumerate(FIELD_TITLES):
                for row, x in enumerate(("field_n_dof", "cpu_s")):
                    axes[row, col].loglog([r[x] for r in g], [max(r[q], 1e-12) for r in g], **style)
        reference = "the exact solution" if s["reference"] == "exact" else f"the reference run {s['reference']}"
        for col, (q, title) in enumerate(FIELD_TITLES.items()):
            for row, xlabel in enumerate(("field unknowns", "CPU time of the field solve [s] (one thread)")):
                ax = axes[row, col]
                for level in (0.01, 0.001):
                    ax.axhline(level, color="k", ls=":", lw=0.8)
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"relative error, {title}")
                ax.grid(alpha=0.3, which="both")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle(f"{scene}: IGA against FEM, errors against {reference}", fontsize=10)
        names.append(_save(fig, folder / f"field_{scene}.png"))
    return names
