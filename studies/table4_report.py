"""The text of the paper's Table 4 beside ours (issue 19, item 6): table4.md of `python -m studies.table4` and the
refinement study's report (studies.refinement_report reads table4.json through it)."""
from __future__ import annotations

import math

# Table 4 of the paper (quoted, not measured): shell N_ctrl^(1/2), shell N_dof, field N_ctrl^(1/3), field N_dof, CPU s
PAPER_TABLE4 = {"NURBS, p = 3 (paper)": (24, 1740, 28, 22040, 4959.0),
                "FEM [13] (paper)": (49, 7032, 54, 159329, 48075.0)}
# The paper's 2 V state of its NURBS run (Sec. 5.2, quoted); its FEM [13] state is only plotted (Fig. 10).
PAPER_STATE = {"NURBS, p = 3 (paper)": (12.05, 5.56, 1.90, 140.8)}


def stored_rows(data: dict) -> list[dict]:
    """table4.json's rows with null read back as NaN."""
    return [{k: (math.nan if v is None and k != "message" else v) for k, v in r.items()} for r in data["runs"]]


def _load(rows: list[dict], label: str) -> str:
    """The load average as run `label` ended: its wall time is comparable only with a run's at a like load."""
    return next(_num(r["load_avg"], ".1f") for r in rows if r["label"] == label)


def _num(value, fmt: str) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def table4_lines(rows: list[dict], analysis: dict, quick: bool) -> list[str]:
    """The paper's Table 4 (quoted) beside our rows (IGA, then FEM, coarse to fine) and the matched-accuracy
    verdict."""
    volts = sorted({r["target_load"] for r in rows if "target_load" in r}) or [2.0]
    head = ("| run | shell N_ctrl^(1/2) | shell N_dof | field N_dof^(1/3) | field N_dof | CPU [s] | wall, 2 ranks [s] "
            f"| {'/'.join(f'{v:g}' for v in volts)} V axial / transverse / polar [µm] | half-cell F_z [pN] "
            "| state error | load avg |")
    lines = [head, "|" + "---|" * 11]
    for name, (n_shell, shell_dof, n_field, field_dof, cpu) in PAPER_TABLE4.items():
        state = PAPER_STATE.get(name)
        lines.append(f"| {name} | {n_shell} | {shell_dof:,} | {n_field} (N_ctrl^(1/3)) | {field_dof:,} | {cpu:,.0f} | — | "
                     + (" / ".join(f"{v:g}" for v in state[:3]) + f" | {state[3]:g}" if state else "— | —")
                     + " | — | — |")
    errors = analysis.get("errors", {})
    def order(r):  # a failed run (no unknowns recorded) last of its method, the triangle shell's last
        return (r["label"].startswith("t4_femshell"), not r["label"].startswith("t4_iga"),
                r["field_n_dof"] if r["field_n_dof"] > 0 else math.inf)

    def shell(r):  # sqrt of control points, or of the triangle shell's nodes (Fig. 4's axis)
        return f"{r['n_ctrl'] ** 0.5:.1f} (FEM n = {r['refinement']})" if r.get("degree") == 1 else r["ctrl_per_dir"]

    for r in sorted(rows, key=order):
        if r["status"] != "ok":
            lines.append(f"| {r['label']} | {r['ctrl_per_dir']} | — | — | — | — | {_num(r['wall_s'], '.1f')} | "
                         f"failed: {r['message']} | — | — | {_num(r['load_avg'], '.1f')} |")
            continue
        mark = " (reference)" if r["label"] == analysis.get("reference") else ""
        lines.append(f"| {r['label']}{mark} | {shell(r)} | {r['shell_n_dof']:,.0f} | "
                     f"{r['field_n_dof'] ** (1 / 3):.1f} | {r['field_n_dof']:,.0f} | {r['cpu_s']:.1f} | "
                     f"{r['wall_s']:.1f} | {r['axial_um']:.4f} / {r['transverse_um']:.4f} / {r['polar_um']:.4f} | "
                     f"{r['force_z_half_pN']:.2f} | {_num(errors.get(r['label']), '.2e')} | {r['load_avg']:.1f} |")
    paper = PAPER_TABLE4["NURBS, p = 3 (paper)"][4] / PAPER_TABLE4["FEM [13] (paper)"][4]
    lines += ["", f"Paper: NURBS / FEM CPU time {paper:.3f} (quoted).", ""]
    if analysis.get("fem_match"):
        ref = analysis["reference"]
        lines.append(f"Ours: the IGA default ({analysis['iga_default']}, state error "
                     f"{errors[analysis['iga_default']]:.2e} against {ref}) is matched by {analysis['fem_match']} "
                     + ("(the reference itself: no coarser FEM run is that close to it)" if analysis["fem_match"] == ref
                        else "(the cheapest FEM run at most that error)")
                     + f": IGA / FEM CPU time {analysis['cpu_ratio']:.3f}, wall time {analysis['wall_ratio']:.3f} "
                     f"(loads {_load(rows, analysis['iga_default'])} and {_load(rows, analysis['fem_match'])}), "
                     f"field unknowns {analysis['field_dof_ratio']:.3f}. "
                     + ("The reference's own error is not estimated (fewer than three runs on its path)."
                        if analysis["resolved"] is None else
                        f"The reference's own error (geometric tail of its path) is {analysis['reference_error']:.2e}"
                        + ("." if analysis["resolved"] else ": the IGA default's error is below it, not resolved.")))
    else:
        lines.append(f"Ours: no match — {analysis.get('reason', '')}.")
    check = analysis.get("cross_check")
    if check:
        rates = ", ".join(_num(check["rate"][k], ".2f") for k in check["rate"])
        lines += ["", f"The reference checked by a converged state: Richardson on {', '.join(check['runs'])} (per "
                  f"quantity, rates {rates} for axial, transverse, polar, force) gives a converged state "
                  f"{check['difference']:.2e} from {analysis['reference']}"
                  + ("" if check.get("iga_default_difference") is None else
                     f" and {check['iga_default_difference']:.2e} from the IGA default")
                  + f" (the extrapolation's own correction: {check['uncertainty']:.2e})."]
    return lines + shell_lines(rows, analysis.get("shells", {}))


def shell_lines(rows: list[dict], shells: dict) -> list[str]:
    """The four measured rows, shell x field method, at the scenes' defaults: CPU time, the triangle shell's state
    difference from the IGA shell's on the same field."""
    if not shells:
        return []
    by = {r["label"]: r for r in rows}
    lines = ["", "Four measured rows, shell x field (each scene's default; CPU time of both ranks, load average as it "
             "ended):", "", "| shell / field | IGA field | FEM field (P2, h = 0.4 µm) | triangle shell vs IGA shell |",
             "|---|---|---|---|"]

    def cell(label):
        r = by[label]
        return f"{label}: {r['cpu_s']:.1f} s (load {r['load_avg']:.1f}), field N_dof {r['field_n_dof']:,.0f}"

    methods = [m for m in ("iga", "fem") if m in shells]
    for name, key in (("IGA shell (p = 3, 24 x 24)", "iga_shell"), ("FEM shell (triangles)", "fem_shell")):
        cells = [cell(shells[m][key]) if m in shells else "—" for m in ("iga", "fem")]
        diff = ("; ".join(f"{m.upper()} field {shells[m]['difference']:.2e}, CPU IGA / FEM shell "
                          f"{shells[m]['cpu_ratio']:.2f}" for m in methods) if key == "fem_shell" else "")
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {diff} |")
    return lines


def table4_markdown(rows: list[dict], analysis: dict, quick: bool) -> str:
    """table4.md: a title, what the rows are and `table4_lines`."""
    return "\n".join(["# Table 4 like for like: the coupled 2 V run with each field method", "", what_rows(quick), "",
                      *table4_lines(rows, analysis, quick)]) + "\n"


def what_rows(quick: bool) -> str:
    """What the times are (or that quick rows are no measurement)."""
    return ("Quick mode: coarse shell and fields, 1 V in one step; the pipeline only, not a measurement." if quick
            else "Generated by `python -m studies.table4`; every time is one run on a shared machine (its load average "
            "beside it).")
