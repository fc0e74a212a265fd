"""Fig. 4 of the paper beside ours, both contact models: the axial diameter at 200 pN against the square root of the
number of control points. `python docs/bead_contact/plot.py` reads the rigid contact's
tweezers_convergence_rigid.json here and the traction contact's uniform k-refinement of docs/study/study.json, writes
fig4_both_contacts.png here. The paper's curves are an image without numbers; its converged value 15.894 um is drawn."""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
PAPER_CONVERGED = 15.894


def main():
    rigid = json.loads((HERE / "tweezers_convergence_rigid.json").read_text())["runs"]
    study = json.loads((HERE.parent / "study" / "study.json").read_text())["runs"]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for p, colour in zip((2, 3, 4, 5), ("C0", "C1", "C2", "C3")):
        rows = sorted((r for r in study if r["study"] == "tweezers" and r["status"] == "ok" and r["degree"] == p
                       and r["grading_ratio"] == 1.0), key=lambda r: r["ctrl_per_dir"])
        ax.plot([r["ctrl_per_dir"] for r in rows], [r["axial_um"] for r in rows], "o--", color=colour, mfc="none",
                label=f"traction (paper's load), uniform, p = {p}")
        rows = sorted((r for r in rigid if r["degree"] == p and r["status"] == "ok"), key=lambda r: r["ctrl_per_dir"])
        ax.plot([r["ctrl_per_dir"] for r in rows], [r["axial_um"] for r in rows], "s-", color=colour,
                label=f"rigid bead, contact-edge knots, p = {p}")
    ax.axhline(PAPER_CONVERGED, color="k", lw=1, label="paper, converged (15.894 um)")
    ax.set_xlabel("control points per direction (N_ctrl^(1/2) of the octant)")
    ax.set_ylabel("axial diameter at 200 pN [um]")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(HERE / "fig4_both_contacts.png", dpi=120)


if __name__ == "__main__":
    main()
