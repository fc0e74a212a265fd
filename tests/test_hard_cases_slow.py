"""Slow hard cases: the p = 3 tweezers result on a fine net against its Richardson limit, the collapsed pole under
refinement, and 3 V coupled (beyond the paper), reached by substepping or stopped clearly."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from test_hard_cases import (OPTIONS, assert_energy_decreases, assert_sane_state, model_of,
                             pole_curvature_spread)
from shell_iga.newton import follow_load_path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OPENBLAS_NUM_THREADS="1")
NETS = (24, 32, 48)


@pytest.fixture(scope="module")
def refinement():
    """Axial diameter at 200 pN (16 steps, Sec. 5.1) and the pole's curvature spread, p = 3, per net size."""
    out = {}
    for n in NETS:
        model = model_of(3, n)
        load, a, info = follow_load_path(model, np.zeros(model.n_dof), np.linspace(0, 200, 17)[1:],
                                         options=OPTIONS)[-1]
        assert info.converged
        assert_energy_decreases(info)
        assert_sane_state(model, a)
        out[n] = model.diameters(a).axial, pole_curvature_spread(model.current_surface(a))
    return out


@pytest.mark.slow
def test_fine_net_agrees_with_the_richardson_limit(refinement):
    h = {n: 1.0 / (n - 3) for n in NETS}  # element size: n - p elements per direction
    f = {n: refinement[n][0] for n in NETS}
    # f(h) = f_inf + C h^r through the three nets: r solves (f24 - f32) / (f32 - f48) = (h24^r - h32^r) / (h32^r - h48^r)
    ratio = (f[24] - f[32]) / (f[32] - f[48])
    r = brentq(lambda r: (h[24] ** r - h[32] ** r) / (h[32] ** r - h[48] ** r) - ratio, 0.1, 8.0)
    f_inf = f[48] + (f[48] - f[32]) / ((h[32] / h[48]) ** r - 1)
    print(f"axial {f}, rate {r:.2f}, Richardson limit {f_inf:.4f} um")
    assert r > 0.5  # monotone convergence, at least at half order
    # with rate r the 48 x 48 error is |f48 - f32| / ((h32 / h48)^r - 1); it is the gap to the limit, and at rate
    # >= 0.5 it is at most 4.5 |f48 - f32|: both must be a small fraction of the diameter
    assert abs(f[48] - f_inf) <= 4.5 * abs(f[48] - f[32])
    assert abs(f[48] - f_inf) <= 5e-3 * f_inf


@pytest.mark.slow
def test_pole_curvature_spread_shrinks_under_refinement(refinement):
    spread = [refinement[n][1] for n in NETS]
    assert spread[0] > spread[1] > spread[2]
    assert spread[2] <= (21 / 45) ** 0.5 * spread[0]  # at least half order in the element size


@pytest.mark.slow
@pytest.mark.mpi
def test_3_volts_coupled_is_reached(tmp_path):
    coarse = ["--set", "discretization.degree=2", "--set", "discretization.ctrl_per_dir=8",
              "--set", "electric.steps=6", "--set", "electric.voltage_V=3.0",
              "--set", "field_mesh.element='P1'", "--set", "field_mesh.geometry_order=1",
              "--set", "field_mesh.membrane_size_um=0.8", "--set", "field_mesh.max_size_um=5.0", "--quiet"]
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(ROOT / "scenes" / "electrodeformation.toml"),
                          *coarse, "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, env=ENV,
                         timeout=3600)
    assert out.returncode == 0, out.stderr[-3000:]
    steps = json.loads((tmp_path / "results.json").read_text())["steps"]
    assert steps[-1]["load"] == 3.0
    for s in steps:  # every step on the paper's criterion: the control net's change below the tolerance
        assert s["fixed_point_criterion"] == "control_net" and s["fixed_point_changes"][-1] < 1e-3
        assert np.isfinite([s["axial_um"], s["transverse_um"], s["polar_um"], s["force_z_half_pN"]]).all()
    # positive DEP: the cell lengthens along the field and the pull grows with the voltage
    axial = [s["axial_um"] for s in steps]
    force = [s["force_z_half_pN"] for s in steps]
    assert np.all(np.diff(axial) > 0) and np.all(np.diff(force) > 0)
