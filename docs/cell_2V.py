"""The README's picture: the cell at rest and at the end of a coupled run, two sections through its axes.

    python docs/cell_2V.py RUN_DIR docs/cell_2V.png

RUN_DIR is a finished run of the default scene (`mpirun -n 2 python -m coupling.run --out RUN_DIR`; the README's
picture: `--set electric.steps=8 --set field_mesh.membrane_size_um=0.6`, 252 s wall at load 7-10). The modelled
octant's edges v = 1 (the plane y = 0) and v = 0 (the plane z = 0) are mirrored into the whole cell's sections.
"""
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coupling.materials import parameter_set  # noqa: E402
from coupling.model import energy_terms, membrane_patch  # noqa: E402
from coupling.state import load_state  # noqa: E402
from shell_iga.model import ShellModel  # noqa: E402


def sections(surface, n=300):
    """(x-z section at y = 0, x-y section at z = 0) of the whole cell, each (m, 2) as (horizontal, x)."""
    u = np.linspace(0.0, 1.0, n)
    xz = surface.evaluate(u, np.ones(n))[:, [2, 0]]  # v = 1: the plane y = 0
    xy = surface.evaluate(u, np.zeros(n))[:, [1, 0]]  # v = 0: the plane z = 0
    mirror = [(1, 1), (1, -1), (-1, -1), (-1, 1)]  # quadrant by quadrant, every other one reversed: one closed curve
    return [np.concatenate([q[::(1 if k % 2 == 0 else -1)] * s for k, s in enumerate(mirror)]) for q in (xz, xy)]


def main(run_dir: Path, out: Path) -> None:
    scene = json.loads((run_dir / "results.json").read_text())["scene"]
    surface, _ = membrane_patch(scene)
    model = ShellModel(surface, parameter_set(scene["material"]), energy_terms(scene))
    _, voltage, a = load_state(run_dir, model.n_dof)
    fig, axes = plt.subplots(1, 2, figsize=(9, 2.5), gridspec_kw={"width_ratios": [12.6, 8]})
    for label, s, style in (("rest", surface, "k--"), (f"{voltage:g} V, 500 kHz", model.current_surface(a), "C3-")):
        for ax, section in zip(axes, sections(s)):
            ax.plot(*section.T, style, label=label)
    for ax, title, horizontal in zip(axes, ("section y = 0", "section z = 0"), ("z (axial, field) [um]",
                                                                                 "y (transverse) [um]")):
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel(horizontal)
        ax.set_ylabel("x (disc axis) [um]")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.25), fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
