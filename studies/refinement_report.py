"""report.md of a study folder: measured tables beside the paper's, what each accuracy level costs, the plots."""
from __future__ import annotations

import json
import math
from pathlib import Path

from coupling.mechanics import PAPER_AXIAL_200PN
from studies.refinement_plots import PAPER_AXIAL_2V, electro_plots, field_plots, sets_plot, tweezers_plots
from studies.refinement_summary import (FEM_PATH, FIELD_LEVELS, FIELD_QUANTITIES, LEVELS, is_fem, ratio_text,
                                        refinement_path)
from studies.table4_report import PAPER_TABLE4, stored_rows, table4_lines, what_rows

PAPER_VOLTAGE = 2.0  # V, the top electrode's final voltage in Sec. 5.2 and Table 4


def _f(x, fmt="{:.4g}") -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


# The machine's 1-minute load average as each run ended (2 cores here): above 2, other jobs shared the run's cores
# and its wall time is longer than a quiet machine's.
LOAD_HEADER = "load"


def _load(row: dict) -> str:
    value = row.get("load_avg")
    return "—" if value is None or not math.isfinite(value) else f"{value:.1f}"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + \
           ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]


def _fit_line(name: str, fit: dict, optimal: int | None = None) -> str:
    rate = f", rate r = {fit['rate']:.2f}" if fit["rate"] is not None else ""
    rate += f" (optimal {optimal})" if rate and optimal is not None else ""
    return (f"- {name}: {_f(fit['value'], '{:.5f}')} µm ± {_f(fit['error'], '{:.1e}')} ({fit['method']}, "
            f"n = {', '.join(f'{n:g}' for n in fit['n_used'])}{rate})")


def _choice_cell(c: dict | None, keys: tuple[str, ...]) -> str:
    """The chosen run's values of keys, in the order the table's caption names them."""
    if c is None:
        return "not reached"
    return " / ".join(_f(c[k], '{:.4g}') if isinstance(c[k], float) else str(c[k]) for k in keys)


def _failed(rows: list[dict], study: str) -> list[str]:
    bad = [r for r in rows if r["study"] == study and r["status"] != "ok"]
    return [f"- **failed** `{r['label']}`: {r['message']}" for r in bad]


def _levels_table(levels: dict, groups: list[str], keys: tuple[str, ...], reference: dict) -> list[str]:
    if not math.isfinite(reference["error"] if reference["error"] is not None else math.nan):
        return ["Not judged: the reference has no error estimate (it needs at least two refinement levels per "
                "direction)."]
    rows = []
    for level in LEVELS:
        entry = levels[f"{level:g}"]
        judged = "" if entry["resolvable"] else " (below the reference's own uncertainty: not judged)"
        cheapest = entry["cheapest"]
        rows.append([f"{100 * level:g} %{judged}",
                     "not reached" if cheapest is None else f"`{cheapest['label']}` ({cheapest['wall_s']:.1f} s)"]
                    + [_choice_cell(entry["by_group"].get(g), keys) for g in groups])
    return [f"Each cell: {' / '.join(keys)} of the cheapest run of that column reaching the level.", ""] + \
        _table(["accuracy", "cheapest run (wall)"] + groups, rows)


def _tweezers_section(rows, s) -> list[str]:
    ok = sorted((r for r in rows if r["study"] == "tweezers" and r["status"] == "ok" and not is_fem(r)),
                key=lambda r: (r["degree"], refinement_path(r), r["ctrl_per_dir"]))
    fem = sorted((r for r in rows if r["study"] == "tweezers" and r["status"] == "ok" and is_fem(r)),
                 key=lambda r: (refinement_path(r), r["refinement"]))
    lines = ["## 1. Optical tweezers: k-refinement of the IGA shell, h-refinement of the FEM shell (Fig. 4)", "",
             "![axial diameter against control points or nodes](tweezers_convergence.png) "
             "![error against wall time](tweezers_cost.png)", ""]
    if s is None:
        return lines + ["No successful run."] + _failed(rows, "tweezers") + [""]
    lines += ["Converged value per degree, on uniform knots and on knots graded toward the bead (ratio of the "
              "longest knot span to the shortest; Richardson extrapolation over control points per direction, "
              "FEM: over elements per octant edge):", ""]
    # a displacement converges at best like h^(p+1), h ~ 1 / (control points per direction); FEM p = 1
    lines += [_fit_line(path, fit, s["degrees"][path] + 1) for path, fit in s["fits"].items()]
    ref = s["reference"]
    if ref is None:
        return lines + ["", "No degree gives an error estimate: no reference value."] + [""]
    lines += ["", f"**Reference (ours): {ref['value']:.5f} µm ± {ref['error']:.1e}** from {s['reference_path']}; "
              f"the paper's converged value is {PAPER_AXIAL_200PN} µm "
              f"({100 * (ref['value'] - PAPER_AXIAL_200PN) / PAPER_AXIAL_200PN:+.2f} %, quoted).", ""]
    lines += _table(["p", "ctrl/dir", "grading", "shell N_dof", "axial [µm]", "rel. error", "wall [s]", "CPU [s]",
                     LOAD_HEADER],
                    [[r["degree"], r["ctrl_per_dir"], ratio_text(r.get("grading_ratio", 1.0)), r["shell_n_dof"],
                      f"{r['axial_um']:.5f}", f"{s['rel_errors'][r['label']]:.1e}", f"{r['wall_s']:.1f}",
                      f"{r['cpu_s']:.1f}", _load(r)] for r in ok])
    lines += _fem_rows(fem, s)
    lines += ["", "What an accuracy level costs (cheapest run reaching it; per refinement path: its control points "
              "or nodes N, unknowns and time):", ""]
    lines += _levels_table(s["levels"], list(s["fits"]), ("n_ctrl", "shell_n_dof", "wall_s"), ref)
    lines += ["", "What grading saves (cheapest uniform run against cheapest graded run per level):", ""]
    lines += _saves_table(s["grading_saves"], s["levels"])
    lines += _methods_table(s["methods"]) if fem else []
    lines += _beside_paper(s)
    return lines + [""] + _failed(rows, "tweezers") + [""]


def _fem_rows(fem: list[dict], s: dict) -> list[str]:
    """The FEM shell's rows (shell_fem, docs/fem_shell.md) against the same reference as the IGA rows."""
    if not fem:
        return []
    return ["", f"{FEM_PATH}: the rotation-free triangle shell (basic shell triangle, linear membrane) with the same "
            "membrane law and loads, n elements per octant edge, N = (n + 1)(n + 2) / 2 nodes; errors against the "
            "same reference:", ""] + _table(
        ["mesh", "n", "nodes N", "sqrt(N)", "shell N_dof", "axial [µm]", "rel. error", "wall [s]", "CPU [s]",
         LOAD_HEADER],
        [[refinement_path(r), r["refinement"], r["n_ctrl"], f"{math.sqrt(r['n_ctrl']):.1f}", r["shell_n_dof"],
          f"{r['axial_um']:.5f}", f"{s['rel_errors'][r['label']]:.1e}", f"{r['wall_s']:.1f}", f"{r['cpu_s']:.1f}",
          _load(r)] for r in fem])


def _methods_table(methods: dict) -> list[str]:
    """Per accuracy level, the cheapest IGA run (any path; uniform knots only) and the cheapest FEM run (CPU time),
    and what FEM costs over each."""
    def run(c):
        return "not reached" if c is None else \
            f"`{c['label']}`: N = {c['n_ctrl']:g}, {c['shell_n_dof']:g} unknowns, {c['cpu_s']:.1f} s CPU " \
            f"({c['wall_s']:.1f} s wall)"

    def ratio(x):
        return "–" if x is None else f"{x['shell_n_dof']:.1f}x unknowns, {x['cpu_s']:.1f}x CPU"

    body = []
    for level, e in methods.items():
        judged = "" if e["resolvable"] else " (not judged)"
        body.append([f"{100 * float(level):g} %{judged}", run(e["IGA"]), run(e["IGA uniform"]), run(e["FEM"]),
                     ratio(e["fem_over_iga"]), ratio(e["fem_over_iga_uniform"])])
    return ["", "The cost per accuracy level for each method (the run of least CPU time reaching it; CPU rather than "
            "wall, as the shared machine's load inflates wall times unevenly):", ""] + \
        _table(["accuracy", "IGA (any degree, knots)", "IGA, uniform knots (the paper's)", "FEM (BST)",
                "FEM over IGA", "FEM over IGA uniform"], body)


def _rate(x) -> str:
    return _f(x, "{:.2f}")


def _beside_paper(s: dict) -> list[str]:
    """The paper's FEM curve (its words; its Fig. 4 is an image we read no numbers from) beside ours: the orders
    of each path's own sequence (Richardson), the orders against the reference, and the cost ratios per level."""
    if FEM_PATH not in s.get("rates", {}):
        return []
    rates, fits = s["rates"], s["fits"]
    own = fits[FEM_PATH]
    uniform = {k: fits[k]["rate"] for k in fits if not k.startswith(FEM_PATH) and "graded" not in k}
    known = [r for r in uniform.values() if r is not None]
    if own["rate"] is None or not known:
        order = "no order to compare (a sequence without a Richardson fit)"
    elif own["rate"] < min(known):
        order = f"in order it converges more slowly than every uniform IGA path ({own['rate']:.2f} against " \
                f"{min(known):.2f}-{max(known):.2f})"
    elif own["rate"] <= max(known):
        order = f"in order it converges no more slowly than the uniform IGA paths ({own['rate']:.2f}, within their " \
                f"{min(known):.2f}-{max(known):.2f}, all far below their optimal orders)"
    else:
        order = f"in order it converges faster than the uniform IGA paths ({own['rate']:.2f} against " \
                f"{min(known):.2f}-{max(known):.2f})"

    def costs(key):
        return "; ".join(f"{100 * float(lv):g} %: {e[key]['shell_n_dof']:.1f}x the unknowns and "
                         f"{e[key]['cpu_s']:.1f}x the CPU time" for lv, e in s["methods"].items() if e[key])

    def verdict(key, against):
        ratios = [e[key] for e in s["methods"].values() if e[key]]
        if not ratios:
            return f"against {against}: no level reached by both"
        more = {k: [x[k] > 1 for x in ratios] for k in ("shell_n_dof", "cpu_s")}
        less = {"shell_n_dof": "fewer", "cpu_s": "less"}
        word = {k: "more" if all(v) else less[k] if not any(v) else f"more or {less[k]}" for k, v in more.items()}
        return f"against {against} it needs {word['shell_n_dof']} unknowns and {word['cpu_s']} CPU time " \
               f"({costs(key)})"

    best = verdict("fem_over_iga", "the cheapest IGA run (any knots)")
    flat = verdict("fem_over_iga_uniform", "the cheapest IGA run on uniform knots (the paper's k-refinement)")
    unreached = [f"{100 * float(lv):g} %" for lv, e in s["methods"].items() if e["IGA"] and not e["FEM"]]
    f = rates[FEM_PATH]
    return ["", "**Beside the paper.** Its Fig. 4 puts the h-refinement of the rotation-free FEM shell of its ref. [13] "
            "(N read as nodes) beside the IGA k-refinement on uniform knots, and its text says \"a much faster "
            "convergence of the present IGA formulation can be observed with respect to the FEM approximation\"; its "
            "Table 4 takes that FEM as converged at N^(1/2) = 49 nodes (7,032 unknowns) against the IGA's 24 control "
            "points (1,740). Its figure is an image: we quote its shape in words, not its values.", "",
            f"Ours. Orders of each path's own sequence (Richardson, in its level ~ 1 / h): FEM {_rate(own['rate'])} "
            f"(limit {_f(own['value'], '{:.4f}')} µm ± {_f(own['error'], '{:.1e}')}; optimal 2); IGA uniform knots "
            + ", ".join(f"{k}: {_rate(r)}" for k, r in uniform.items()) + ". Against the reference, in N^(1/2): FEM "
            f"between consecutive levels {', '.join(_rate(r) for r in f['consecutive'])} (these grow only where the "
            "sequence nears its crossing of the reference, when its own limit lies beyond it); least squares over "
            "each path's finest four: " + ", ".join(f"{k}: {_rate(v['finest'])}" for k, v in rates.items())
            + " (graded paths reach the reference's own uncertainty within a few nets, and a sequence whose limit "
            "lies beyond the reference crosses it: these say little).", "",
            f"So our FEM shell: {order}. Per accuracy level, {best}; {flat}"
            + (f"; reached by IGA only: {', '.join(unreached)}" if unreached else "") + "."]


def _saves_table(saves: dict, levels: dict) -> list[str]:
    def run(c):
        return "not reached" if c is None else f"`{c['label']}`: {c['shell_n_dof']} unknowns, {c['wall_s']:.1f} s"

    rows = []
    for level, entry in saves.items():
        judged = "" if levels[level]["resolvable"] else " (not judged)"
        factor = "–" if entry["saves"] is None else \
            f"{entry['saves']['shell_n_dof']:.1f}x unknowns, {entry['saves']['wall_s']:.1f}x time"
        rows.append([f"{100 * float(level):g} %{judged}", run(entry["uniform"]), run(entry["graded"]), factor])
    return _table(["accuracy", "uniform knots", "graded knots", "grading saves"], rows)


def _sets_section(rows, s) -> list[str]:
    lines = ["## 2. Parameter sets 1-4 (Fig. 6)", "", "![diameters against force](sets_diameters.png)", ""]
    if s:
        lines += _table(["set", "axial [µm]", "transverse [µm]", "polar [µm]", "wall [s]"],
                        [[k, f"{v['axial_um']:.3f}", f"{v['transverse_um']:.3f}", f"{v['polar_um']:.3f}",
                          f"{v['wall_s']:.1f}"] for k, v in sorted(s.items())])
    return lines + [""] + _failed(rows, "sets") + [""]


def _electro_section(rows, s) -> list[str]:
    ok = sorted((r for r in rows if r["study"] == "electro" and r["status"] == "ok"), key=lambda r: r["wall_s"])
    lines = ["## 3. Electro-deformation: IGA shell and FEM shell + FEM field (Fig. 8, Table 4)", "",
             "![axial diameter against shell control points and wall time](electro_convergence.png) "
             "![time split per run](electro_timing.png)", ""]
    if s is None:
        return lines + ["No successful run."] + _failed(rows, "electro") + [""]
    ref = s["reference"]
    lines += [_fit_line("shell direction (finest field)", s["shell_fit"]),
              _fit_line("field direction (n = 1 / membrane size, finest shell)", s["field_fit"]), "",
              f"**Reference (ours): {ref['value']:.4f} µm ± {_f(ref['error'], '{:.1e}')}** ({ref['method']}) "
              f"{_at_voltage(ok)}; the paper's axial diameter at 2 V is {PAPER_AXIAL_2V} µm (quoted).", ""]
    lines += _table(["run", "shell p / ctrl / N_dof", "field element / h [µm] / N_dof", "axial [µm]", "rel. error",
                     "wall [s]", "CPU [s]", "shell [s]", "field mesh / solve / traction [s]", LOAD_HEADER],
                    [[r["label"], _electro_shell(r),
                      f"{r['element']} / {r['membrane_size_um']:g} / {r['field_n_dof']}", f"{r['axial_um']:.4f}",
                      f"{s['rel_errors'][r['label']]:.1e}", f"{r['wall_s']:.0f}", f"{r['cpu_s']:.0f}",
                      f"{r['shell_s']:.0f}", f"{r['mesh_s']:.0f} / {r['solve_s']:.0f} / {r['traction_s']:.0f}",
                      _load(r)] for r in ok])
    lines += _fem_shell_lines(s)
    groups = sorted(g for g in s["levels"][f"{LEVELS[0]:g}"]["by_group"])
    lines += ["", "What an accuracy level costs (per field element: the FEM unknowns and the field's time; per shell "
              "degree: the IGA unknowns; the FEM shell's column its own runs):", ""]
    lines += _levels_table(s["levels"], groups, ("field_n_dof", "field_s", "shell_n_dof", "wall_s"), ref)
    return lines + [""] + _failed(rows, "electro") + [""]


def _electro_shell(r) -> str:
    """The shell column: p / control points per direction / N_dof, or the triangle shell's n / nodes / N_dof."""
    if is_fem(r):
        return f"FEM n = {r['refinement']} / {r['n_ctrl']} nodes / {r['shell_n_dof']}"
    return f"{r['degree']} / {r['ctrl_per_dir']} / {r['shell_n_dof']}"


def _fem_shell_lines(s) -> list[str]:
    """Fig. 8's FEM curve: the triangle shell's rows against the IGA reference, their orders and own limit."""
    if "fem_fit" not in s:
        return []
    fit, rates = s["fem_fit"], ", ".join(_f(q, "{:.2f}") for q in s["fem_rates"])
    return ["", f"FEM shell (the basic shell triangle, `discretization.method = \"fem\"`, n elements per octant "
            f"edge, at the finest field): its error against the IGA reference falls at orders {rates} in h ~ 1 / n "
            f"between its levels; its own limit by Richardson is {fit['value']:.4f} µm ± {_f(fit['error'], '{:.1e}')} "
            f"({fit['method']}), {100 * (fit['value'] / s['reference']['value'] - 1):+.2f} % from the IGA "
            "reference."]


FIELD_INTRO = [
    "Both methods solve eq. (39) on the same problem: the membrane patch, the box, the media, the boundary "
    "conditions, and both sample the field at the shell's own quadrature points, so two runs of a scene are "
    "compared point by point. One process each, one field solve per run, timed (CPU, one thread; the wall time "
    "beside it depends on the machine's other jobs) from the solver's construction to the traction samples "
    "(FEM: gmsh mesh, its move onto the exact membrane and the anchors, dolfinx assembly and Krylov solve, sampling; "
    "IGA: the fluid frame and patches, vectorised assembly, SuperLU, sampling at (u, v)).",
    "",
    "What IGA's exact geometry buys: its patches *are* the membrane (the fluid and the interior patch share the "
    "shell's NURBS face), so the membrane, its normal and the jump's support carry no geometric error at any "
    "resolution, and the traction is taken at the shell's (u, v) with no point location. FEM meshes the membrane "
    "with curved (order 2) triangles, the traction depends on the normal and on the gradient on each side, and "
    "both the geometry and the gradient carry the mesh's error. What the smooth basis buys: a spline of degree p on "
    "n elements per direction has n + p functions per direction, about one unknown per element at any degree, "
    "where P2 on tetrahedra has one per vertex and one per edge; the jump (a value) converges at best like "
    "h^(p+1) and the traction (quadratic in the gradients) like h^p, or faster where the error is smooth. What the "
    "FEM mesh costs: gmsh on the membrane, whose size must resolve the dimple's curvature, and many more "
    "unknowns per accuracy; what IGA costs: quadrature cells split at both the shell's and the field's knots, so "
    "that its assembly, not its direct solve, is its time, and a cell's matrix grows like (p + 1)^9. Orders are "
    "observed between the two finest runs of each path against h ~ N^(-1/3).",
    ""]


def _field_section(rows, summary) -> list[str]:
    lines = ["## 4. The field alone: IGA (p = 2, 3, 4) against FEM (P1, P2), like for like", ""] + FIELD_INTRO
    if not summary:
        return lines + ["No successful run."] + _failed(rows, "field") + [""]
    for scene, s in summary.items():
        against = "the exact single-shell solution" if s["reference"] == "exact" else \
            f"the reference run `{s['reference']}` (the finest run of the path whose two finest runs differ least; " \
            f"its own error, that last change: traction {_f(s['reference_error']['traction_error'], '{:.1e}')})"
        lines += [f"### {scene}: errors against {against}", "",
                  f"![errors against unknowns and time](field_{scene}.png)", ""]
        ok = sorted((r for r in rows if r["study"] == "field" and r["scene"] == scene and r["status"] == "ok"),
                    key=lambda r: (r["method"], r["field_degree"], r["field_n_dof"]))
        lines += _table(["run", "unknowns", "jump", "traction", "force [pN] (error)", "CPU [s]", "wall [s]",
                         "mesh or patches / solve / traction [s wall]"],
                        [[f"`{r['label']}`", r["field_n_dof"], _f(r["jump_error"], "{:.1e}"),
                          _f(r["traction_error"], "{:.1e}"),
                          f"{r['force_z_half_pN']:.4f} ({_f(r['force_error'], '{:.1e}')})", f"{r['cpu_s']:.2f}",
                          f"{r['wall_s']:.2f}",
                          f"{r['mesh_s']:.2f} / {r['solve_s']:.2f} / {r['traction_s']:.2f}"] for r in ok])
        lines += ["", "Observed orders (finest two runs of each path, h ~ N^(-1/3)): " + "; ".join(
            f"{path}: " + ", ".join(f"{FIELD_TITLES[q]} {_f(e['rates'][q], '{:.2f}')}" for q in FIELD_QUANTITIES)
            for path, e in s["paths"].items()) + ".", "",
            "Cheapest run (least CPU time) reaching each level, per method and per path (unknowns, CPU s):", ""]
        groups = ["iga", "fem"] + list(s["paths"])
        body = []
        for q in FIELD_QUANTITIES:
            for level in FIELD_LEVELS:
                entry = s["levels"][f"{q} {level:g}"]
                judged = "" if entry["resolvable"] else " (finer than the reference can tell: not judged)"
                body.append([f"{FIELD_TITLES[q]} {100 * level:g} %{judged}"]
                            + [_field_choice(entry["by_group"].get(g)) for g in groups])
        lines += _table(["error", "IGA (any p)", "FEM (any element)"] + list(s["paths"]), body)
        lines += ["", _goal_line(scene, s["goal"]), ""]
    return lines + _failed(rows, "field") + [""]


FIELD_TITLES = {"jump_error": "jump", "traction_error": "traction", "force_error": "force"}


def _field_choice(c: dict | None) -> str:
    return "not reached" if c is None else f"`{c['label']}`: {c['field_n_dof']}, {c['cpu_s']:.2f} s"


def _goal_line(scene: str, goal: dict | None) -> str:
    """Issue 13's goal, measured: the FEM P2 default's traction accuracy with a tenth of its unknowns, faster."""
    if goal is None:
        return f"Goal ({scene}): no FEM P2 run at the scene's default membrane size."
    fem = goal["fem"]
    head = (f"**Goal ({scene})**: the FEM P2 default `{fem['label']}` has traction error "
            f"{fem['traction_error']:.2e} with {fem['field_n_dof']} unknowns in {fem['cpu_s']:.2f} s CPU "
            f"({fem['wall_s']:.2f} s wall). ")
    if goal["iga_fewest_unknowns"] is None:
        return head + "No IGA run reaches it."
    few, fast = goal["iga_fewest_unknowns"], goal["iga_fastest"]
    verdict = "met" if goal["unknowns_ratio"] <= 0.1 and goal["cpu_ratio"] < 1 else "not met"
    return head + (f"IGA reaches it with {few['field_n_dof']} unknowns (`{few['label']}`, "
                   f"{goal['unknowns_ratio']:.3f} of FEM's, 1/{1 / goal['unknowns_ratio']:.1f}) and fastest in "
                   f"{fast['cpu_s']:.2f} s CPU (`{fast['label']}`, {goal['cpu_ratio']:.2f} of FEM's CPU time; wall "
                   f"{goal['wall_ratio']:.2f}): a tenth of the unknowns and less time: {verdict}.")


def _table4(rows) -> list[str]:
    ok = [r for r in rows if r["study"] == "electro" and r["status"] == "ok"]
    lines = ["## Table 4 beside ours", "",
             "Paper rows are quoted (MATLAB, one Xeon E5-2660 v3, CPU time). Our rows are measured here: CPU time is "
             "the sum over both MPI ranks; the shell's N_dof is after the octant's symmetry reduction; for the field "
             "N_ctrl^(1/3) is read as N_dof^(1/3).", ""]
    body = [[name, *[f"{v:,}" if isinstance(v, int) else f"{v:,.0f} s" for v in values], "quoted"]
            for name, values in PAPER_TABLE4.items()]
    for r in sorted(ok, key=lambda r: r["wall_s"]):
        unlike = "" if r["target_load"] == PAPER_VOLTAGE else f", not the paper's {PAPER_VOLTAGE:g} V: not comparable"
        shell = f"{math.sqrt(r['n_ctrl']):.1f} (FEM n = {r['refinement']})" if is_fem(r) else r["ctrl_per_dir"]
        body.append([f"ours `{r['label']}`", shell, f"{r['shell_n_dof']:,}",
                     f"{r['field_n_dof'] ** (1 / 3):.0f}", f"{r['field_n_dof']:,}",
                     f"{r['cpu_s']:,.0f} s (wall {r['wall_s']:,.0f} s)",
                     f"measured, to {r['target_load']:g} V{unlike}"])
    return lines + _table(["discretisation", "shell N_ctrl^(1/2)", "shell N_dof", "field N_ctrl^(1/3)",
                           "field N_dof", "CPU time", "source"], body) + [""]


def _table4_like(folder: Path) -> list[str]:
    """The rows of `python -m studies.table4` (its table4.json copied into `folder`): each field method at matched
    accuracy beside the paper's Table 4; nothing without that file."""
    path = folder / "table4.json"
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    return ["## Table 4 like for like: each field method at matched accuracy", "",
            "The coupled 2 V scene on `mpirun -n 2` with the IGA field (`scenes/electrodeformation_iga.toml`) and the "
            "FEM P2 field (`scenes/electrodeformation.toml`, `field_mesh.membrane_size_um` = h), from `table4.json` of "
            "`python -m studies.table4` (docs/table4.md: the rows, the matching rule, the commands). State error: the "
            "largest relative difference of the 2 V diameters and force from the reference run. "
            + what_rows(data["quick"]), "",
            *table4_lines(stored_rows(data), data["match"], data["quick"]), ""]


def _at_voltage(ok: list[dict]) -> str:
    """At which voltage our runs end, said beside any value set next to the paper's 2 V one."""
    volts = sorted({r["target_load"] for r in ok})
    at = f"at {', '.join(f'{v:g}' for v in volts)} V"
    return at if volts == [PAPER_VOLTAGE] else f"{at}, not the paper's {PAPER_VOLTAGE:g} V: not comparable"


def _lessons(rows: list[dict], summary: dict) -> list[str]:
    """The measured answer in a few lines: IGA unknowns per degree at an accuracy level; where coupled time goes;
    what the IGA field costs against the FEM P2 default's accuracy."""
    out = []
    tw = summary["tweezers"]
    if tw and tw.get("levels"):
        for level in LEVELS:
            entry = tw["levels"].get(f"{level:g}")
            if entry is None:  # a study.json written before this level was reported (--report-only)
                continue
            reached = {g: c for g, c in entry["by_group"].items() if c is not None}
            if not entry["resolvable"]:  # as the level table says: finer than the reference can tell
                out.append(f"- Shell (tweezers), {100 * level:g} % on the axial diameter: not judged (below the "
                           "reference's own uncertainty).")
            elif reached:
                costs = "; ".join(f"{g}: {c['shell_n_dof']} unknowns, {c['wall_s']:.1f} s" for g, c in reached.items())
                missing = [g for g, c in entry["by_group"].items() if c is None]
                out.append(f"- Shell (tweezers), {100 * level:g} % on the axial diameter: {costs}"
                           + (f"; not reached by {', '.join(missing)}" if missing else "") + ".")
    ok = [r for r in rows if r["study"] == "electro" and r["status"] == "ok"]
    if ok:
        r = max(ok, key=lambda r: r["wall_s"])
        share = {k: 100 * r[k] / r["wall_s"] for k in ("shell_s", "mesh_s", "solve_s", "traction_s")}
        out.append(f"- Coupled run `{r['label']}` ({r['wall_s']:.0f} s wall): shell {share['shell_s']:.0f} %, "
                   f"field mesh {share['mesh_s']:.0f} %, field solve {share['solve_s']:.0f} %, traction sampling "
                   f"{share['traction_s']:.0f} %, the rest ({100 - sum(share.values()):.0f} %: start-up, imports, "
                   f"form compilation, output) of the wall time, with {r['shell_n_dof']} shell unknowns against "
                   f"{r['field_n_dof']} field unknowns.")
    for scene, f in (summary.get("field") or {}).items():  # None without field rows
        goal = f["goal"]
        if goal and goal["iga_fewest_unknowns"]:
            out.append(f"- Field alone ({scene}): the FEM P2 default's traction error "
                       f"({100 * goal['fem']['traction_error']:.2g} %) takes IGA {goal['unknowns_ratio']:.2f} of "
                       f"its unknowns and {goal['cpu_ratio']:.2f} of its CPU time (section 4).")
    return ["Measured here:", ""] + out if out else []


def write_report(folder: Path, rows: list[dict], summary: dict, quick: bool) -> list[str]:
    """Plots and report.md in `folder`; returns the PNG names written."""
    pngs = []
    if summary["tweezers"]:
        pngs += tweezers_plots(rows, summary["tweezers"], folder)
    pngs += sets_plot(rows, folder)
    if summary["electro"]:
        pngs += electro_plots(rows, summary["electro"], folder)
    if summary["field"]:
        pngs += field_plots(rows, summary["field"], folder)
    lines = ["# What accuracy costs: the IGA shell, the FEM field and the IGA field", "",
             f"Generated by `python -m studies.refinement{' --quick' if quick else ''}` (table: `study.csv`, "
             "`study.json`). Errors are relative to OUR extrapolated converged value; times are wall "
             "(`time.perf_counter`) and CPU (`time.process_time`, or the MPI children's rusage) on a shared "
             "2-core machine; the tables' `load` column is the 1-minute load average as each run ended (above 2, other "
             "jobs shared its cores and its wall time is longer than on a quiet machine). " + ("Quick mode: coarse meshes and few load steps, a smoke test, not a converged "
                                   "study." if quick else ""), "",
             *_lessons(rows, summary), ""]
    studies = {r["study"] for r in rows}
    if "tweezers" in studies:
        lines += _tweezers_section(rows, summary["tweezers"])
    if "sets" in studies:
        lines += _sets_section(rows, summary["sets"])
    if "electro" in studies:
        lines += _electro_section(rows, summary["electro"])
    if "field" in studies:
        lines += _field_section(rows, summary["field"])
    lines += _table4(rows) + _table4_like(folder)
    (folder / "report.md").write_text("\n".join(lines))
    return pngs
