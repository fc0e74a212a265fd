"""Fig. 4 of the paper beside ours, all three contact models: the axial diameter at 200 pN against the control points
per direction. `python docs/bead_contact/plot.py` reads the glued contacts' grid (tweezers_grid.json here, written by
`python -m benchmarks.tweezers_grid`: the bead-axis patch, knots at the contact edge) and the traction contact's
uniform k-refinement of docs/study/study.json, writes fig4_both_contacts.png here. The paper's curves are an image
without numbers; its converged value 15.894 um is drawn."""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
PAPER_CONVERGED = 15.894
DEGREES = (2, 3, 4, 5)
COLOURS = ("C0", "C1", "C2", "C3")


def curve(rows, p):
    """(N, axial) of the nets of degree p that reached 200 pN, the last row of each net (a rerun replaces a run)."""
    last = {r["ctrl_per_dir"]: r for r in rows if r["degree"] == p}
    done = sorted((n, r["axial_um"]) for n, r in last.items() if r["status"] == "ok")
    return [n for n, _ in done], [a for _, a in done]


def main(grid_json=HERE / "tweezers_grid.json", study_json=HERE.parent / "study" / "study.json",
         png=HERE / "fig4_both_contacts.png"):
    grid = json.loads(Path(grid_json).read_text())["runs"]
    study = json.loads(Path(study_json).read_text())["runs"]
    traction = [r for r in study if r["study"] == "tweezers" and r["grading_ratio"] == 1.0]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    for p, colour in zip(DEGREES, COLOURS):
        left.plot(*curve(traction, p), "o--", color=colour, mfc="none", label=f"p = {p}")
        for contact, style in (("rigid", "s-"), ("hinged", "^:")):
            rows = [r for r in grid if r["contact"] == contact and r["knots"] == "bead_axis"]
            right.plot(*curve(rows, p), style, color=colour, label=f"{contact}, p = {p}")
    left.axhline(PAPER_CONVERGED, color="k", lw=1, label="paper, converged (15.894 um)")
    left.set_title("the paper's load (traction), uniform knots", fontsize=9)
    right.set_title("glued bead: clamped (rigid) and hinged edge, knots at the edge", fontsize=9)
    for ax in (left, right):
        ax.set_xlabel("control points per direction")
        ax.set_ylabel("axial diameter at 200 pN [um]")
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=120)


if __name__ == "__main__":
    main()
