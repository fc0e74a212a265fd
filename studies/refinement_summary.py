"""Per-study conclusions from the run table: the extrapolated converged value, the cheapest run per accuracy."""
from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np

from studies.extrapolation import Extrapolation, best_extrapolation, cheapest, extrapolate, relative_error

LEVELS = (0.01, 0.005, 0.001)
RESOLVABLE = 1 / 3  # a level is judged only if the reference's own estimated error is below a third of it


def _ok(rows: list[dict], study: str) -> list[dict]:
    return [r for r in rows if r["study"] == study and r["status"] == "ok" and math.isfinite(r["axial_um"])]


def _choice(row: dict | None, reference: float, keys: tuple[str, ...]) -> dict | None:
    if row is None:
        return None
    return {"label": row["label"], "rel_error": relative_error(row["axial_um"], reference),
            **{k: row[k] for k in keys}}


def _levels(rows: list[dict], reference: float, error: float, groups: dict[str, list[dict]],
            keys: tuple[str, ...]) -> dict:
    """For each level: is it resolvable, the cheapest run of all, and the cheapest of each group."""
    out = {}
    for level in LEVELS:
        out[f"{level:g}"] = {
            "resolvable": bool(math.isfinite(error) and error / abs(reference) < RESOLVABLE * level),
            "cheapest": _choice(cheapest(rows, reference, level), reference, keys),
            "by_group": {g: _choice(cheapest(members, reference, level), reference, keys)
                         for g, members in groups.items()}}
    return out


def _with_errors(rows: list[dict], reference: float) -> dict:
    return {r["label"]: relative_error(r["axial_um"], reference) for r in rows}


def ratio_text(ratio: float | list) -> str:
    """A grading ratio as a label: 16, or 32x64 for a [u, v] pair."""
    return "x".join(f"{r:g}" for r in ratio) if isinstance(ratio, list) else f"{ratio:g}"


FEM_PATH = "FEM (BST)"  # the rotation-free triangle shell (shell_fem), Fig. 4's h-refinement curve


def is_fem(row: dict) -> bool:
    """A row of the FEM shell (rows written before it existed have no method)."""
    return row.get("method") == "fem"


def level_of(row: dict) -> float:
    """A tweezers row's refinement level: control points per direction (IGA), elements per octant edge (FEM);
    either is proportional to sqrt(N) and to 1 / h."""
    return row["refinement"] if is_fem(row) else row["ctrl_per_dir"]


def refinement_path(row: dict) -> str:
    """The sequence a tweezers row belongs to: its degree, and its grading ratio unless the knots are uniform
    (rows written before grading existed have no ratio); the FEM shell's, with its tip grading unless uniform."""
    ratio = row.get("grading_ratio", 1.0)
    if is_fem(row):
        return FEM_PATH if ratio == 1 else f"{FEM_PATH} tip-graded {ratio:g}"
    return f"p={row['degree']}" if ratio == 1 else f"p={row['degree']} graded {ratio_text(ratio)}"


def h_rates(n, errors) -> list[float | None]:
    """Observed orders between consecutive levels n (h ~ 1 / n): log(e_k / e_k+1) / log(n_k+1 / n_k); None where
    an error is zero (a sequence crossing its reference)."""
    return [math.log(errors[k] / errors[k + 1]) / math.log(n[k + 1] / n[k]) if min(errors[k], errors[k + 1]) > 0
            else None for k in range(len(n) - 1)]


def tail_rate(n, errors, count: int = 4) -> float | None:
    """Least-squares order of the finest `count` levels, -dlog(error) / dlog(n); None without two positive errors."""
    pairs = [(a, e) for a, e in list(zip(n, errors))[-count:] if e > 0]
    if len(pairs) < 2:
        return None
    return float(-np.polyfit(np.log([a for a, _ in pairs]), np.log([e for _, e in pairs]), 1)[0])


def _uniform_against_graded(levels: dict) -> dict:
    """Per level, the cheapest uniform and the cheapest graded run, and what grading saves: the uniform run's
    unknowns and wall time over the graded run's."""
    out = {}
    for level, entry in levels.items():
        best = {}
        for kind in ("uniform", "graded"):
            reached = [c for g, c in entry["by_group"].items()
                       if c is not None and not g.startswith(FEM_PATH) and ("graded" in g) == (kind == "graded")]
            best[kind] = min(reached, key=lambda c: c["wall_s"]) if reached else None
        u, g = best["uniform"], best["graded"]
        saves = {k: u[k] / g[k] for k in ("shell_n_dof", "wall_s")} if u and g else None
        out[level] = {**best, "saves": saves}
    return out


def tweezers_summary(rows: list[dict]) -> dict | None:
    """Fig. 4: per refinement path (degree, uniform or graded knots; the FEM shell's meshes) a Richardson
    extrapolation over its level; the reference is the best-estimated IGA one, so that the FEM rows are judged
    against the same value as the IGA rows."""
    ok = _ok(rows, "tweezers")
    if not ok:
        return None
    paths = {}
    for r in sorted(ok, key=lambda r: (is_fem(r), r["degree"], "graded" in refinement_path(r), level_of(r))):
        paths.setdefault(refinement_path(r), []).append(r)
    fits = {k: extrapolate([level_of(r) for r in g], [r["axial_um"] for r in g]) for k, g in paths.items()}
    iga = {k: e for k, e in fits.items() if not k.startswith(FEM_PATH)}
    best = best_extrapolation(iga)
    degrees = {k: g[0]["degree"] for k, g in paths.items()}
    if best is None:  # e.g. one net per path (a --run subset): the report still lists each path's value
        return {"fits": {k: asdict(e) for k, e in fits.items()}, "degrees": degrees, "reference": None}
    path_ref, ref = best
    # A sequence can stall by chance (two nets giving nearly one value); the next-best path is an independent
    # estimate of the same limit, so the gap to it bounds the reference's error from below.
    second = best_extrapolation({k: e for k, e in iga.items() if k != path_ref})
    if second is not None and abs(second[1].value - ref.value) > ref.error:
        ref = replace(ref, error=abs(second[1].value - ref.value),
                      method=f"{ref.method}; error: the gap to {second[0]}")
    keys = ("degree", "ctrl_per_dir", "grading_ratio", "n_ctrl", "shell_n_dof", "wall_s", "cpu_s")
    levels = _levels(ok, ref.value, ref.error, paths, keys)
    return {"fits": {k: asdict(e) for k, e in fits.items()}, "degrees": degrees,
            "reference": asdict(ref), "reference_path": path_ref,
            "rel_errors": _with_errors(ok, ref.value), "levels": levels,
            "grading_saves": _uniform_against_graded(levels),
            "rates": {k: _path_rates(g, ref.value) for k, g in paths.items()},
            "methods": _methods(ok, ref.value, ref.error)}


def _path_rates(g: list[dict], reference: float) -> dict:
    """A path's observed orders against the reference in sqrt(N) ~ 1 / h: between consecutive levels, and the
    least-squares order of its finest four."""
    n = [math.sqrt(r["n_ctrl"]) for r in g]
    errors = [abs(r["axial_um"] - reference) for r in g]
    return {"levels": [level_of(r) for r in g], "consecutive": h_rates(n, errors), "finest": tail_rate(n, errors)}


def _methods(ok: list[dict], reference: float, error: float) -> dict:
    """Per accuracy level and method (IGA: any path; IGA on uniform knots, the paper's k-refinement; FEM: any mesh),
    the run of least CPU time reaching it (CPU, not wall: the shared machine's load inflates wall times unevenly)
    and what FEM costs over each IGA choice there."""
    keys = ("label", "n_ctrl", "shell_n_dof", "wall_s", "cpu_s")
    groups = {"IGA": [r for r in ok if not is_fem(r)],
              "IGA uniform": [r for r in ok if not is_fem(r) and r.get("grading_ratio", 1.0) == 1],
              "FEM": [r for r in ok if is_fem(r)]}
    out = {}
    for level in LEVELS:
        best = {m: _choice(cheapest(g, reference, level, cost="cpu_s"), reference, keys) for m, g in groups.items()}
        f = best["FEM"]
        ratios = {m: {k: f[k] / best[m][k] for k in ("shell_n_dof", "cpu_s")} if best[m] and f else None
                  for m in ("IGA", "IGA uniform")}
        out[f"{level:g}"] = {
            "resolvable": bool(math.isfinite(error) and error / abs(reference) < RESOLVABLE * level), **best,
            "fem_over_iga": ratios["IGA"], "fem_over_iga_uniform": ratios["IGA uniform"]}
    return out


def _finest(rows: list[dict]) -> dict:
    return max(rows, key=lambda r: (r["degree"], r["ctrl_per_dir"], r["element"], -r["membrane_size_um"]))


def electro_summary(rows: list[dict]) -> dict | None:
    """Axial diameter at the final voltage: the finest run corrected by Richardson along the shell (ctrl_per_dir at
    the finest field) and along the field (1 / membrane size at the finest shell), the two errors added in
    quadrature. With two levels per direction the correction is zero and the error is the last change."""
    rows_ok = _ok(rows, "electro")
    ok = [r for r in rows_ok if not is_fem(r)]  # the IGA shell's: the reference is theirs, as for the tweezers
    fem = sorted((r for r in rows_ok if is_fem(r)), key=level_of)
    if not ok:
        return None
    top = _finest(ok)
    shell = [r for r in ok if (r["degree"], r["element"], r["membrane_size_um"])
             == (top["degree"], top["element"], top["membrane_size_um"])]
    fld = [r for r in ok if (r["degree"], r["ctrl_per_dir"], r["element"])
           == (top["degree"], top["ctrl_per_dir"], top["element"])]
    e_shell = extrapolate([r["ctrl_per_dir"] for r in shell], [r["axial_um"] for r in shell])
    e_field = extrapolate([1 / r["membrane_size_um"] for r in fld], [r["axial_um"] for r in fld])
    value = top["axial_um"] + (e_shell.value - top["axial_um"]) + (e_field.value - top["axial_um"])
    error = math.hypot(e_shell.error, e_field.error)
    ref = Extrapolation(value, error, None, f"finest run {top['label']} + shell and field corrections", ())
    keys = ("degree", "ctrl_per_dir", "shell_n_dof", "element", "membrane_size_um", "field_n_dof", "wall_s",
            "cpu_s", "shell_s", "field_s")
    groups = {e: [r for r in ok if r["element"] == e] for e in sorted({r["element"] for r in ok})}
    groups.update({f"p={p}": [r for r in ok if r["degree"] == p] for p in sorted({r["degree"] for r in ok})})
    if fem:
        groups[FEM_PATH] = fem
    out = {"shell_fit": asdict(e_shell), "field_fit": asdict(e_field), "reference": asdict(ref),
           "rel_errors": _with_errors(ok + fem, value), "levels": _levels(ok + fem, value, error, groups, keys)}
    if len(fem) >= 2:  # the FEM shell's own limit (h ~ 1 / n) and its errors' orders against the IGA reference
        own = extrapolate([r["refinement"] for r in fem], [r["axial_um"] for r in fem])
        out["fem_fit"] = asdict(own)
        out["fem_rates"] = h_rates([r["refinement"] for r in fem], [out["rel_errors"][r["label"]] for r in fem])
    return out


def sets_summary(rows: list[dict]) -> dict | None:
    ok = _ok(rows, "sets")
    if not ok:
        return None
    return {r["parameter_set"]: {k: r[k] for k in ("axial_um", "transverse_um", "polar_um", "wall_s")} for r in ok}


FIELD_LEVELS = (0.01, 0.001)
FIELD_QUANTITIES = ("jump_error", "traction_error", "force_error")


def _field_ok(rows: list[dict], scene: str) -> list[dict]:
    return [r for r in rows if r["study"] == "field" and r["scene"] == scene and r["status"] == "ok"
            and all(math.isfinite(r[q]) for q in FIELD_QUANTITIES)]


def _rate(g: list[dict], quantity: str) -> float | None:
    """Observed order of the finest two runs of a path against h ~ N^(-1/3): -dlog(error) / dlog(h)."""
    if len(g) < 2 or min(g[-2][quantity], g[-1][quantity]) <= 0:
        return None
    return -3.0 * math.log(g[-1][quantity] / g[-2][quantity]) / math.log(g[-1]["field_n_dof"] / g[-2]["field_n_dof"])


def field_summary(rows: list[dict]) -> dict | None:
    """Per scene (sphere, rbc): the reference and its own estimated error, per refinement path the runs and the
    observed orders, the cheapest run (CPU time: studies.refinement_field) per method and path to each level per
    quantity, and the goal: the IGA run matching the FEM P2 default's traction error with the fewest unknowns and
    in the least time."""
    from studies.refinement_field import FEM_DEFAULT, path_of

    out = {}
    for scene in ("sphere", "rbc"):
        ok = _field_ok(rows, scene)
        if not ok:
            continue
        paths = {}
        for r in sorted(ok, key=lambda r: (r["method"], r["field_degree"], r["field_n_dof"])):
            paths.setdefault(path_of(r), []).append(r)
        reference = ok[0]["reference"]
        own = dict.fromkeys(FIELD_QUANTITIES, 0.0)  # exact: no error of its own
        if reference != "exact":  # the error of the reference's path's second-finest row is its last change
            g = next(g for g in paths.values() if g[-1]["label"] == reference)
            own = {q: g[-2][q] if len(g) >= 2 else math.nan for q in FIELD_QUANTITIES}
        judged = [r for r in ok if r["label"] != reference]
        keys = ("label", "field_n_dof", "cpu_s", "wall_s", "field_s")
        groups = {m: [r for r in judged if r["method"] == m] for m in ("iga", "fem")}
        groups.update({k: [r for r in g if r["label"] != reference] for k, g in paths.items()})
        levels = {}
        for q in FIELD_QUANTITIES:
            for level in FIELD_LEVELS:
                levels[f"{q} {level:g}"] = {
                    "resolvable": bool(math.isfinite(own[q]) and own[q] < RESOLVABLE * level),
                    "by_group": {k: _pick(_fastest_within(g, q, level), keys + (q,))
                                 for k, g in groups.items()}}
        out[scene] = {"reference": reference, "reference_error": own, "levels": levels,
                      # orders from the runs with an error: on the reference's path, those before it
                      "paths": {k: {"labels": [r["label"] for r in g],
                                    "rates": {q: _rate([r for r in g if r["label"] != reference], q)
                                              for q in FIELD_QUANTITIES}} for k, g in paths.items()},
                      "goal": _goal(judged, FEM_DEFAULT[scene])}
    return out or None


def _fastest_within(rows: list[dict], quantity: str, level: float) -> dict | None:
    """The run of least CPU time whose (already relative) error is at most level."""
    good = [r for r in rows if r[quantity] <= level]
    return min(good, key=lambda r: r["cpu_s"]) if good else None


def _pick(row: dict | None, keys: tuple[str, ...]) -> dict | None:
    return None if row is None else {k: row[k] for k in keys}


def _goal(rows: list[dict], h: float) -> dict | None:
    """The traction error of the FEM P2 run at the scene's membrane size h, and the IGA runs reaching it with the
    fewest unknowns and the least CPU time."""
    fem = next((r for r in rows if r["method"] == "fem" and r["field_degree"] == "P2"
                and math.isclose(r["membrane_size_um"], h)), None)
    if fem is None:
        return None
    keys = ("label", "field_n_dof", "cpu_s", "wall_s", "field_s", "traction_error")
    good = [r for r in rows if r["method"] == "iga" and r["traction_error"] <= fem["traction_error"]]
    fewest = min(good, key=lambda r: r["field_n_dof"]) if good else None
    fastest = min(good, key=lambda r: r["cpu_s"]) if good else None
    return {"fem": _pick(fem, keys), "iga_fewest_unknowns": _pick(fewest, keys), "iga_fastest": _pick(fastest, keys),
            "unknowns_ratio": fewest["field_n_dof"] / fem["field_n_dof"] if good else None,
            "cpu_ratio": fastest["cpu_s"] / fem["cpu_s"] if good else None,
            "wall_ratio": fastest["wall_s"] / fem["wall_s"] if good else None}


def summarise(rows: list[dict]) -> dict:
    return {"tweezers": tweezers_summary(rows), "electro": electro_summary(rows), "sets": sets_summary(rows),
            "field": field_summary(rows)}
