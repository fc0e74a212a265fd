"""The field study (`python -m studies.refinement --only field`): the IGA field at p = 2, 3, 4 under h-refinement against
FEM P1 and P2, like for like: the same membrane patch, box, media and boundary conditions, one process each (the
IGA solve is serial; one FEM process makes the two times comparable on a shared 2-core machine).

Two scenes: the sphere (scenes/sphere_field.toml), whose errors are against the exact single-shell solution, and the
RBC at rest (scenes/rbc_field.toml), whose errors are against a reference run: the finest run of the refinement path
whose two finest runs differ least in traction, so that the reference is the best-converged run of either method.
Both methods sample the field at the shell's own quadrature points (FEM through the anchors, IGA through (u, v)),
so two runs of one scene are compared point by point, weighted by the quadrature's areas: relative L2 errors of the
jump and of the traction over the membrane, and the relative error of the half-cell z force.

Each run is one field solve in this process (`make_field_solver(...).solve`), timed from the solver's construction
(IGA: the fluid frame; FEM: nothing) to the traction samples; imports are paid once, before any run. The cost the
study compares is the CPU time (`time.process_time`, one thread: BLAS is held to one): on this shared machine the
wall time of one run measured 1-4x its CPU time depending on the other jobs (load 5-10 on 2 cores).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from coupling.errors import RunFailed
from coupling.membrane_norms import relative_l2
from coupling.scene import SceneError, load_scene
from studies.refinement_runs import NAN, SCENES, RunSpec

SPHERE, RBC = "sphere_field.toml", "rbc_field.toml"
SAMPLES = "samples.npz"  # each run's membrane samples: points, area, jump, traction (the RBC errors read them)
# Elements (u and v, interior, offset, near, far) of the coarsest IGA level per scene; level f has f times each.
# The offset layer is the thinnest (0.15 of the membrane -> intermediate gap): one element per level.
IGA_BASE = {SPHERE: (2, 2, 1, 2, 2), RBC: (4, 2, 1, 2, 2)}
IGA_FAR_RATIO = {SPHERE: 1.0, RBC: 3.0}  # as the scenes: the sphere's box is near, the RBC's electrodes are far
# FEM membrane sizes h (um) per scene, coarse first, and the scenes' own (the P2 default the goal is measured on).
FEM_SIZES = {SPHERE: (1.0, 0.7, 0.5, 0.35), RBC: (0.8, 0.6, 0.4, 0.3)}
FEM_DEFAULT = {"sphere": 0.5, "rbc": 0.4}
# Levels f per degree. Each field element has one p + 2 point rule, split only across map knots of low continuity
# (field_iga.operator), and the solve is MUMPS, so a row costs about its factorisation: RBC p = 3 at f = 4 (14,798
# unknowns) 12.9 s CPU against 46.8 s with the former split cells and SuperLU, f = 5 (26,117) 34 s (load 8-10).
# So p = 3 goes one level further, to f = 5: the reference's own error (its path's last change) fell from 8.3e-4 to
# 3.3e-4 in traction, about a third of the 0.1 % level. p = 4 is split across the RBC shell's C2 knots (the measured
# rule), so it costs most per unknown: 7.8 / 17.5 / 27.7 s CPU at f = 1 / 2 / 3; f = 3 is its finest.
IGA_LEVELS = {SPHERE: {2: (1, 2, 3, 4), 3: (1, 2, 3), 4: (1, 2, 3)}, RBC: {2: (1, 2, 3), 3: (1, 2, 3, 4, 5), 4: (1, 2, 3)}}
QUICK = {"iga": {2: (1, 2)}, "fem": {"P2": (1.5, 1.0)}}  # the sphere only: the pipeline, in seconds
ERRORS = ("jump_error", "traction_error", "force_error")


def _iga(scene: str, p: int, f: int) -> RunSpec:
    uv, interior, offset, near, far = (f * n for n in IGA_BASE[scene])
    return RunSpec("field", f"{_short(scene)}_iga_p{p}_f{f}", scene.replace(".toml", "_iga.toml"),
                   (f"field_iga.degree={p}", f"field_iga.elements_uv={uv}",
                    f"field_iga.elements_interior={interior}", f"field_iga.elements_offset={offset}",
                    f"field_iga.elements_near={near}", f"field_iga.elements_far={far}",
                    f"field_iga.far_ratio={IGA_FAR_RATIO[scene]}"))


def _fem(scene: str, element: str, h: float) -> RunSpec:
    return RunSpec("field", f"{_short(scene)}_fem_{element}_h{h:g}", scene,
                   ("electric.method='fem'", f"field_mesh.element='{element}'", f"field_mesh.membrane_size_um={h}"))


def _short(scene: str) -> str:
    return scene.split("_")[0]


def field_specs(quick: bool) -> list[RunSpec]:
    """Sphere then RBC; per scene the IGA paths (p = 2, 3, 4, levels f) and the FEM paths (P1, P2, sizes h)."""
    if quick:
        return [_iga(SPHERE, p, f) for p, levels in QUICK["iga"].items() for f in levels] + \
               [_fem(SPHERE, e, h) for e, sizes in QUICK["fem"].items() for h in sizes]
    return [spec for scene in (SPHERE, RBC)
            for spec in [_iga(scene, p, f) for p, levels in IGA_LEVELS[scene].items() for f in levels]
            + [_fem(scene, e, h) for e in ("P1", "P2") for h in FEM_SIZES[scene]]]


def path_of(row: dict) -> str:
    """The refinement path of a field row: its scene, method and degree (IGA p, FEM element)."""
    return f"{row['scene']} {row['method'].upper()} {row['field_degree']}"


def run_field_spec(spec: RunSpec, folder: Path) -> dict:
    """One field solve in this process; its samples go to folder/samples.npz (and membrane_001.csv, the format of
    studies.crosscheck); any exception becomes a failed row."""
    from mpi4py import MPI

    from coupling.fields.interface import exact_sphere
    from coupling.fields.factory import make_field_solver
    from coupling.model import membrane_patch
    from shell_iga.quadrature import gauss_quadrature

    scene = load_scene(SCENES / spec.scene, list(spec.overrides))
    e = scene["electric"]
    load = e["voltage_V"] if e["applied"] == "electrodes" else e["field_V_per_m"]
    surface, _ = membrane_patch(scene)
    quad = gauss_quadrature(surface)
    folder.mkdir(parents=True, exist_ok=True)
    for old in (SAMPLES, "membrane_001.csv"):  # a rerun row starts clean
        (folder / old).unlink(missing_ok=True)
    field, message, t0, cpu0 = None, "", time.perf_counter(), time.process_time()
    try:
        field = make_field_solver(scene, quad, MPI.COMM_SELF).solve(surface, load)
    except (RunFailed, SceneError) as err:  # the model's failures (degenerate patches, meshing): the study goes
        # on; a programming error is raised
        message = f"{type(err).__name__}: {err}".splitlines()[0]
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    row = _row(spec, scene, field, wall, cpu, folder, message)
    if field is None:
        return row
    np.savez(folder / SAMPLES, points=field.points, area=field.area, jump=field.jump, traction=field.traction)
    field.write_csv(folder / "membrane_001.csv")
    if e["applied"] == "uniform":
        exact = exact_sphere(scene, load)
        row.update(errors(field.area, field.jump, field.traction, exact.jump(field.points),
                          exact.traction(field.points)))
    return row


def errors(area, jump, traction, jump_ref, traction_ref) -> dict:
    """Relative L2 errors over the membrane (weights: the samples' areas) and the half-cell z force's error."""
    force, force_ref = float(area @ traction[:, 2]), float(area @ traction_ref[:, 2])
    return {"jump_error": relative_l2(area, jump, jump_ref), "traction_error": relative_l2(area, traction, traction_ref),
            "force_error": abs(force - force_ref) / abs(force_ref)}


def _row(spec: RunSpec, scene: dict, field, wall: float, cpu: float, folder: Path, message: str) -> dict:
    iga = scene["electric"]["method"] == "iga"
    m, r = scene["field_mesh"], scene.get("field_iga", {})
    ok = field is not None
    t = field.timings if ok else {}
    row = {"study": "field", "label": spec.label, "status": "ok" if ok else "failed", "message": message,
           "scene": _short(spec.scene), "method": "iga" if iga else "fem",
           "field_degree": f"p={r['degree']}" if iga else m["element"],
           "refinement": float(r["elements_uv"]) if iga else 1.0 / m["membrane_size_um"],
           "degree": scene["discretization"]["degree"], "ctrl_per_dir": scene["discretization"]["ctrl_per_dir"],
           "element": f"NURBS p={r['degree']}" if iga else m["element"],
           "membrane_size_um": NAN if iga else m["membrane_size_um"],
           "field_n_dof": field.stats["n_dof"] if ok else NAN, "field_n_cells": field.stats["n_cells"] if ok else NAN,
           "force_z_half_pN": field.force_z_half() if ok else NAN, "wall_s": wall, "cpu_s": cpu,
           "field_s": sum(t.get(k, NAN) for k in ("mesh_s", "solve_s", "traction_s")) if ok else NAN,
           **{k: t.get(k, NAN) for k in ("mesh_s", "solve_s", "traction_s")},
           **dict.fromkeys(ERRORS, NAN), "reference": "exact" if scene["electric"]["applied"] == "uniform" else "",
           "folder": str(folder)}
    return row


def _samples(row: dict) -> dict:
    with np.load(Path(row["folder"]) / SAMPLES) as data:
        return {k: data[k] for k in data.files}


def assign_reference(rows: list[dict], scene: str = "rbc") -> str | None:
    """The RBC rows' errors against the reference run (in place); returns its label (None: no successful run).

    The reference is the finest run (most unknowns) of the path whose two finest runs differ least in traction:
    that difference estimates the reference's own error, and it is the error of the path's second-finest row.
    """
    ok = [r for r in rows if r["study"] == "field" and r["scene"] == scene and r["status"] == "ok"]
    if not ok:
        return None
    paths = {}
    for r in sorted(ok, key=lambda r: r["field_n_dof"]):
        paths.setdefault(path_of(r), []).append(r)
    samples = {r["label"]: _samples(r) for r in ok}

    def difference(a, b):
        s, t = samples[a["label"]], samples[b["label"]]
        if np.abs(s["points"] - t["points"]).max() > 1e-9:
            raise ValueError(f"{a['label']} and {b['label']}: the membrane samples are not at the same points")
        return errors(t["area"], s["jump"], s["traction"], t["jump"], t["traction"])["traction_error"]

    changes = {k: difference(g[-2], g[-1]) for k, g in paths.items() if len(g) >= 2}
    finest = paths[min(changes, key=changes.get)][-1] if changes else max(ok, key=lambda r: r["field_n_dof"])
    ref = samples[finest["label"]]
    for r in ok:
        s = samples[r["label"]]
        r.update(errors(ref["area"], s["jump"], s["traction"], ref["jump"], ref["traction"]), reference=finest["label"])
    return finest["label"]
