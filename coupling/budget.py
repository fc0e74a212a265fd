"""What a scene's shell and field will cost before they are built: unknowns, memory (and the shell's seconds per load
step), from laws fitted to measured runs; a shell or field that cannot fit this machine's memory is refused by the key
that sizes it.

Measured (tweezers scene, p = 3, uniform knots, one 12.5 pN step, `/usr/bin/time -f %M`, load average ~0.3):
ctrl_per_dir 16 / 32 / 48 gave 549 / 2613 / 6213 unknowns, peak RSS 120 / 291 / 597 MB and a first step (10 Newton
iterations) of 1.0 / 3.2 / 12.6 s: memory grows by ~80 kB per unknown over a ~100 MB interpreter, the step by
unknowns^1.5. At ctrl_per_dir = 200 (117,021 unknowns) the law gives 9.5 GB; the issue's run had 4.4 GB after 60 s,
still setting up.
"""
from __future__ import annotations

import numpy as np

from field_iga.space import unknowns_bound

from coupling.scene import SceneError, typed

BASE_GB = 0.1
GB_PER_DOF = 8.0e-5  # at p = 3; the basis and quadrature arrays scale with (p + 1)^2
STEP_S_AT, STEP_DOF = 12.6, 6213


def shell_estimate(scene) -> tuple[int, float, float]:
    """(unknowns, peak memory in GB, seconds per load step) of the scene's shell: 3 per control point, an upper
    bound on the reduced count (the octant's symmetry planes fix some)."""
    d = typed(scene).discretization
    n_dof = 3 * d.ctrl_per_dir ** 2
    memory = BASE_GB + GB_PER_DOF * n_dof * ((d.degree + 1) / 4) ** 2
    return n_dof, memory, STEP_S_AT * (n_dof / STEP_DOF) ** 1.5


# The FEM field's gmsh mesh (meshes.domain: h(d) = min(h0 + g d, h_max), d the distance to the membrane): the cells
# of the layers around the membrane, int A dd / (h0 + g d)^3 = A / (2 g h0^2), plus the box's at h_max. Fitted to the
# 8 FEM meshes of docs/study/study.json (RBC h0 = 0.8-0.3 um, sphere 1.0-0.35 um): cells within -6 / +8 %.
CELLS_PER_BOX, CELLS_PER_LAYER = 7.51, 13.66
# n_dof = a cells + b cells^(2/3) (the membrane's and the box's faces), same 8 runs: within -5 / +5 %
UNKNOWNS_PER_CELL = {"P1": (0.256, 3.53), "P2": (2.42, 12.8)}
RBC_AREA = 0.698  # the RBC octant's area / a sphere's of the same radius (shell's quadrature: 16.761 um^2 at 3.91 um)
# Peak RSS of one field solve, one process (`/usr/bin/time -f %M`, scenes/rbc_field.toml and rbc_field_iga.toml, load
# 9-11): FEM P2 5056 / 16244 unknowns (membrane_size_um 0.8 / 0.3) 224 / 281 MB, linear: ~0.2 GB of interpreter,
# dolfinx and PETSc per rank and 5.1 kB per unknown. IGA p = 3, 3106 / 12428 unknowns (the scene's [field_iga]
# and every element count doubled) 411 / 1794 MB: MUMPS's fill grows faster than the unknowns, as n^1.46 above
# the same 0.2 GB. Applied to the IGA bound (6-13 % over), the estimate errs on the safe side.
FIELD_BASE_GB = {"fem": 0.2, "iga": 0.2}
FIELD_GB = {"fem": lambda n: 5.1e-6 * n, "iga": lambda n: 0.211 * (n / 3106) ** 1.46}


# The triangle shell (discretization.method = "fem") hands gmsh its triangles as the membrane (meshes.triangulated):
# where their edges h_t are shorter than membrane_size_um = h0, the cells next to the membrane take h_t, a layer of
# CELLS_PER_FINE_TRIANGLE A (1 / h_t^2 - 1 / h0^2) more, h_t the mean edge of n^2 equilateral triangles on the octant.
# Fitted to the 2 V runs of docs/fem_shell.md section 5.2 (P2, h0 = 0.4 um, n = 16 / 24 / 32: 10,436 / 14,992 /
# 19,690 unknowns): 10,461 / 14,569 / 20,202, within -2.8 / +2.6 %; the IGA shell's law alone gave 10,278 at every n.
CELLS_PER_FINE_TRIANGLE = 10.0


def fem_field_cells(scene) -> float:
    """The FEM field's gmsh cells in the octant, from the size field's keys [field_mesh], the membrane's area and,
    on the triangle shell, its triangles' size."""
    s = typed(scene)
    m, g = s.field_mesh, s.geometry
    area = np.pi * g.radius_um ** 2 / 2 * (RBC_AREA if g.shape == "rbc" else 1.0)
    cells = (CELLS_PER_BOX * float(np.prod(m.box_um)) / m.max_size_um ** 3
             + CELLS_PER_LAYER * area / (2 * m.growth * m.membrane_size_um ** 2))
    if s.discretization.method == "fem":
        edge_sq = 4 * area / (np.sqrt(3) * s.discretization.fem_elements_per_edge ** 2)
        cells += CELLS_PER_FINE_TRIANGLE * area * max(1 / edge_sq - 1 / m.membrane_size_um ** 2, 0.0)
    return cells


def fem_field_unknowns(scene) -> int:
    """The FEM field's unknowns (its results.json n_dof) from fem_field_cells."""
    a, b = UNKNOWNS_PER_CELL[typed(scene).field_mesh.element]
    cells = fem_field_cells(scene)
    return int(a * cells + b * cells ** (2 / 3))


def field_estimate(scene) -> tuple[str, int, float] | None:
    """(the key that sizes it, unknowns, peak memory in GB of all ranks' field data) of the scene's field; None
    without one."""
    s = typed(scene)
    if "electric" not in s.effects:
        return None
    method = s.electric.method
    if method == "fem":
        key, n_dof = f"field_mesh.membrane_size_um = {s.field_mesh.membrane_size_um:g}", fem_field_unknowns(s)
    else:
        from coupling.fields.iga import resolution  # [field_iga] as the solver reads it (imports no MPI)

        r = s.field_iga
        n_dof = unknowns_bound(resolution(s))
        key = (f"field_iga.elements_uv = {r.elements_uv} (degree {r.degree}, elements_interior / offset / "
               f"near / far {r.elements_interior} / {r.elements_offset} / {r.elements_near} / {r.elements_far})")
    return key, n_dof, FIELD_GB[method](n_dof)


def available_gb() -> float | None:
    """MemAvailable of /proc/meminfo in GB (None where there is none)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 2 ** 20
    except OSError:
        return None
    return None


def check_budget(scene, shell: bool = True, ranks: int = 1) -> str:
    """The lines to print before the first solve (the shell's when `shell`, the field's when the scene has one);
    SceneError naming the sizing key when the shell, the field or the two together exceed the available memory.
    scene: a Scene or its resolved dict."""
    scene = typed(scene)
    free = available_gb()
    parts, lines = [], []  # (key, what, GB)
    if shell:
        n_dof, memory, step_s = shell_estimate(scene)
        parts.append((f"discretization.ctrl_per_dir = {scene.discretization.ctrl_per_dir}",
                      f"{n_dof} shell unknowns", memory))
        lines.append(f"[run] shell: up to {n_dof} unknowns; estimated ~{memory:.2g} GB and ~{step_s:.2g} s per load "
                     "step")
    field = field_estimate(scene)
    if field is not None:
        key, n_dof, memory = field
        method = scene.electric.method
        memory += ranks * FIELD_BASE_GB[method]
        parts.append((key, f"{n_dof} field unknowns", memory))
        lines.append(f"[run] field ({method}): {'about' if method == 'fem' else 'up to'} {n_dof} unknowns; "
                     f"estimated ~{memory:.2g} GB over {ranks} rank{'s' if ranks > 1 else ''}")
    if free is None:
        return "\n".join(lines)
    total = sum(p[2] for p in parts)
    if total > free:
        key, what, memory = max(parts, key=lambda p: p[2])  # the larger part is the one to shrink
        hint = ("use fewer control points (graded knots: discretization.grading_ratio)" if key.startswith("disc")
                else "a coarser field (larger field_mesh.membrane_size_um or growth)" if key.startswith("field_mesh")
                else "fewer field_iga elements or a lower field_iga.degree")
        raise SceneError(f"{key}: about {what} need ~{memory:.1f} GB (estimated; {total:.1f} GB with the rest of "
                         f"the run), more than the {free:.1f} GB available; {hint}")
    return "\n".join(lines[:-1] + [lines[-1] + f" ({free:.1f} GB available)"]) if lines else ""
