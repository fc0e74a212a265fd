"""Can a cell that keeps its area and volume fit inside the paper's 2 V diameters (12.05 x 5.56 x 1.90 um)?

`python docs/study/polar_bound.py` prints, for a membrane area S, the largest volume enclosed by a flat-faced body
with a half-round rim (the parallel body of a stadium: flat faces at x = +-h/2 over a stadium of width w and
straight length l, rounded by h/2) that fits the box axial x transverse x polar:
    V = A_i h + L_i pi h^2 / 8 + pi h^3 / 6,   S = 2 A_i + L_i pi h / 2 + pi h^2,
with A_i, L_i the area and perimeter of the inner stadium. Among bodies confined to a slab these shapes hold the
most volume for their area (a flat face costs area 1 per area 1 of footprint, the least possible), so the
numbers are a practical bound, not a proof. The reference cell (Evans-Fung, Table 1) has A0 = 134.09 um^2 and
V0 = 94.09 um^3; at 2 V our model keeps V0 to 6e-5 and grows the area by 0.7 %.
"""
import numpy as np
from scipy.optimize import brentq

A0, V0 = 134.090, 94.091  # um^2, um^3: shell_iga.geometry.exact_rbc_area_volume()
PAPER_2V = (12.05, 5.56, 1.90)  # axial, transverse, polar [um]


def largest_volume(area, box=PAPER_2V, n=400):
    """Largest V of the stadium-rim bodies with surface area <= area inside the box (axial, transverse, polar)."""
    axial, transverse, polar = box
    best = 0.0
    for h in np.linspace(0.2, polar, 60):
        w = np.linspace(0.0, transverse - h, n)[:, None]
        length = np.linspace(0.0, axial - h, n)[None, :]
        fits = w + length <= axial - h
        inner_area = w * length + np.pi * w ** 2 / 4
        perimeter = 2 * length + np.pi * w
        volume = inner_area * h + perimeter * np.pi * h ** 2 / 8 + np.pi * h ** 3 / 6
        surface = 2 * inner_area + perimeter * np.pi * h / 2 + np.pi * h ** 2
        best = max(best, np.max(np.where(fits & (surface <= area), volume, 0.0)))
    return best


if __name__ == "__main__":
    for label, area in (("rest area A0", A0), ("our area at 2 V (+0.7 %)", 1.007 * A0)):
        print(f"{label:28s} {area:7.2f} um^2: largest volume in the paper's box {largest_volume(area):6.2f} um^3 "
              f"(the cell holds {V0:.2f})")
    needed = brentq(lambda s: largest_volume(s) - V0, A0, 1.3 * A0)
    print(f"area needed to hold V0 in the paper's box: {needed:.2f} um^2 (+{100 * (needed / A0 - 1):.1f} %)")
