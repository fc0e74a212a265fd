"""What a scene's shell will cost before it is built: unknowns, memory and seconds per load step, from laws fitted to
measured runs; a shell that cannot fit this machine's memory is refused by the key that sizes it.

Measured (tweezers scene, p = 3, uniform knots, one 12.5 pN step, `/usr/bin/time -f %M`, load average ~0.3):
ctrl_per_dir 16 / 32 / 48 gave 549 / 2613 / 6213 unknowns, peak RSS 120 / 291 / 597 MB and a first step (10 Newton
iterations) of 1.0 / 3.2 / 12.6 s: memory grows by ~80 kB per unknown over a ~100 MB interpreter, the step by
unknowns^1.5. At ctrl_per_dir = 200 (117,021 unknowns) the law gives 9.5 GB; the issue's run had 4.4 GB after 60 s,
still setting up.
"""
from __future__ import annotations

import os

from coupling.scene import SceneError

BASE_GB = 0.1
GB_PER_DOF = 8.0e-5  # at p = 3; the basis and quadrature arrays scale with (p + 1)^2
STEP_S_AT, STEP_DOF = 12.6, 6213


def shell_estimate(scene: dict) -> tuple[int, float, float]:
    """(unknowns, peak memory in GB, seconds per load step) of the scene's shell: 3 per control point, an upper
    bound on the reduced count (the octant's symmetry planes fix some)."""
    d = scene["discretization"]
    n_dof = 3 * d["ctrl_per_dir"] ** 2
    memory = BASE_GB + GB_PER_DOF * n_dof * ((d["degree"] + 1) / 4) ** 2
    return n_dof, memory, STEP_S_AT * (n_dof / STEP_DOF) ** 1.5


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


def check_shell_budget(scene: dict, ranks: int = 1) -> str:
    """The line to print before the first solve; SceneError when the estimate exceeds the available memory."""
    n_dof, memory, step_s = shell_estimate(scene)
    free = available_gb()
    d = scene["discretization"]
    if free is not None and memory > free:
        raise SceneError(f"discretization.ctrl_per_dir = {d['ctrl_per_dir']}: about {n_dof} shell unknowns need "
                         f"~{memory:.1f} GB (estimated), more than the {free:.1f} GB available; use fewer control "
                         "points (graded knots: discretization.grading_ratio)")
    return (f"[run] shell: up to {n_dof} unknowns; estimated ~{memory:.2g} GB and ~{step_s:.2g} s per load step "
            f"({free:.1f} GB available)" if free is not None else "")
