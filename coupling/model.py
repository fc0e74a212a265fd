"""Scene -> shell model: the membrane patch, the energy terms and Newton's options a scene asks for, and the cell's
measures every mechanics-bearing step reports (diameters, area, volume).

Imports shell_iga only: a scene without the electric effect never touches gmsh, dolfinx or MPI.
"""
from __future__ import annotations

import weakref
from functools import partial

import numpy as np

from coupling.materials import resolved_material
from coupling.scene import GRADE_TOWARD, MECHANICS, SceneError, typed
from shell_iga.bead_patch import bead_axis_octant
from shell_iga.geometry import UNIFORM, contact_grading, rbc_octant, sphere_octant
from shell_iga.kinematics import current_state, normal_and_area
from shell_iga.model import ShellModel
from shell_iga.newton import NewtonOptions
from shell_iga.nurbs import held_ratio

OCTANTS = 8  # the modelled octant is one eighth of the cell


def knot_grading(discretization, contact_diameter_um: float | None = None) -> tuple:
    """(ratio, toward) of the u and v knot spans (shell_iga.nurbs.graded_breaks) a typed [discretization] asks for,
    or the EdgeGradings of grade_toward = 'contact_edge' (the bead contact of diameter contact_diameter_um).

    With discretization.grading_ctrl = n0 < ctrl_per_dir (z_tip, rim, pole) the ratio is the one of n0 control
    points: the finer net keeps that net's smallest span at the graded end and lowers its ratio (held_ratio).
    Measured (traction contact, p = 3, [32, 64] held at 10): 16, 20, 24, 32 and 40 control points reach 200 pN
    (17.0751 to 17.0792 um against 17.0448 at 10), where the unheld ratio on 24 stalls at 148 pN: the tip spans are
    the scale the traction's collapse is resolved at (docs/graded_knots.md, docs/bead_contact.md)."""
    ratio = discretization.grading_ratio
    if discretization.grade_toward == "contact_edge":
        return contact_grading(contact_diameter_um, float(ratio))
    ratio_u, ratio_v = ratio if isinstance(ratio, tuple) and len(ratio) == 2 else (np.ravel(ratio)[0],) * 2
    toward_u, toward_v = GRADE_TOWARD[discretization.grade_toward]
    held, p, n = discretization.grading_ctrl or 0, discretization.degree, discretization.ctrl_per_dir
    if held and held < n:
        ratio_u, ratio_v = (held_ratio(n - p, held - p, float(r)) for r in (ratio_u, ratio_v))
    return (float(ratio_u), toward_u), (UNIFORM if toward_v is None else (float(ratio_v), toward_v))


FIT_TOLERANCE = 0.01
"""Largest meridian fit error, relative to the cell's radius, of an Evans-Fung patch a scene may use: a strongly
graded coarse net leaves the pole's region to one long knot span, and the fitted cell is another cell (measured:
p = 2, 8 x 8, ratio [32, 64] misses the meridian by 0.31 um and the reference area by +5 %)."""


# The fitted patches, kept (NurbsSurface is immutable): a run builds the patch for the shell and again for the IGA
# field's frame, a study's field row after the study built it (measured: 0.066 s of the field study's 0.64 s CPU
# IGA row rbc_iga_p2_f2). Keyed by (shape, R, degree, ctrl_per_dir, grading); a study alternates a few nets.
_PATCHES: dict = {}
PATCHES_KEPT = 8


def membrane_patch(scene):
    """The reference octant patch of the scene and its geometric fit error [um] (0 for the exact sphere)."""
    s = typed(scene)
    g, d = s.geometry, s.discretization
    if d.grade_toward == "contact_knot":
        fit = partial(bead_axis_octant, d.degree, d.ctrl_per_dir - d.degree, d.ctrl_per_dir - d.degree,
                      s.tweezers.contact_diameter_um, R=g.radius_um, hinged=s.tweezers.contact == "hinged")
        patch, _, error = fit()
        if error > FIT_TOLERANCE * g.radius_um:
            # A net too coarse for the edge zone's spans (ctrl_per_dir = 7 at p = 2, 3: one of 5 or 4 outer spans
            # on the zone's 2 % of u, 0.055 / 0.040 um) fits the cell on equal outer spans (0.023 / 0.012 um)
            patch, _, error = fit(zone=None)
        _check_fit(d, error, g.radius_um, "surface")
        return patch, error
    grading = knot_grading(d, s.tweezers.contact_diameter_um if s.tweezers is not None else None)
    key = (g.shape, float(g.radius_um), int(d.degree), int(d.ctrl_per_dir), grading)
    if key not in _PATCHES:
        while len(_PATCHES) >= PATCHES_KEPT:
            _PATCHES.pop(next(iter(_PATCHES)))
        _PATCHES[key] = ((sphere_octant(g.radius_um, d.degree, d.ctrl_per_dir, grading), 0.0) if g.shape == "sphere"
                         else rbc_octant(d.degree, d.ctrl_per_dir, R=g.radius_um, grading=grading))
    patch, error = _PATCHES[key]
    _check_fit(d, error, g.radius_um, "meridian")
    return patch, error


def _check_fit(d, error: float, radius_um: float, curve: str) -> None:
    if error <= FIT_TOLERANCE * radius_um:
        return
    limit = f"{error:.3g} um (> {FIT_TOLERANCE * radius_um:.3g} um)"
    if curve == "surface":  # contact_knot: its grading is fixed, only the net can change
        raise SceneError(f"discretization.ctrl_per_dir = {d.ctrl_per_dir}: with degree {d.degree} the Evans-Fung "
                         f"surface about the bead axis is fitted to {limit}; add control points")
    ratio = list(d.grading_ratio) if isinstance(d.grading_ratio, tuple) else d.grading_ratio  # as the TOML
    raise SceneError(f"discretization.grading_ratio = {ratio!r}: with degree {d.degree} and "
                     f"{d.ctrl_per_dir} control points per direction the Evans-Fung {curve} is fitted to "
                     f"{limit}; grade less or add control points")


def energy_terms(scene) -> tuple[str, ...]:
    return tuple(t for t in MECHANICS if t in typed(scene).effects)


def newton_options(scene) -> tuple[NewtonOptions, int]:
    s = typed(scene).solver
    return NewtonOptions(residual_rtol=s.tolerance, increment_rtol=s.tolerance,
                         max_iterations=s.max_iterations), s.max_cuts


def mechanics_info(scene, model: ShellModel, fit_error: float) -> dict:
    d = typed(scene).discretization
    params = model.shell.params
    ratio = list(d.grading_ratio) if isinstance(d.grading_ratio, tuple) else d.grading_ratio
    return {"method": "iga", "degree": d.degree, "ctrl_per_dir": d.ctrl_per_dir, "grading_ratio": ratio,
            "grade_toward": d.grade_toward, "knots_u": model.surface.knots[0].tolist(),
            "knots_v": model.surface.knots[1].tolist(), "n_ctrl": int(model.surface.n_ctrl),
            "n_dof": int(model.n_dof), "n_dof_unreduced": 3 * int(model.surface.n_ctrl),
            "terms": list(energy_terms(scene)), "fit_error_um": float(fit_error),
            "material": resolved_material(params, OCTANTS * model.shell.reference_volume)}


_REFERENCE_AREA = weakref.WeakKeyDictionary()  # model -> its reference cell's area, um^2


def cell_measures(model: ShellModel, a: np.ndarray) -> dict:
    """Whole-cell area and enclosed volume (eq. 8) and their changes relative to the reference cell: what the local
    area and volume penalties hold (docs/paper_gaps.md's polar-gap argument rests on them)."""
    def area(x):
        return OCTANTS * float(model.quad.weight @ normal_and_area(current_state(model.quad, x))[1])

    x = model.current_control_points(a)
    if model not in _REFERENCE_AREA:  # the reference cell's, once: half of this record's cost at every step
        _REFERENCE_AREA[model] = area(model.X)
    area, area0 = area(x), _REFERENCE_AREA[model]
    volume, volume0 = OCTANTS * model.shell.volume(x.ravel()), OCTANTS * model.shell.reference_volume
    return {"area_um2": area, "area_change": area / area0 - 1.0, "volume_um3": volume,
            "volume_change": volume / volume0 - 1.0}


def state_record(model: ShellModel, step: int, load: float, a: np.ndarray) -> dict:
    """The per-step values every mechanics-bearing run reports: load, diameters, area and volume."""
    d = model.diameters(a)
    return {"step": step, "load": float(load), "axial_um": d.axial, "transverse_um": d.transverse,
            "polar_um": d.polar, **cell_measures(model, a)}
