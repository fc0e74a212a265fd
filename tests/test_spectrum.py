"""The deformation spectrum: the exact single-shell sphere's force against frequency (its limits, its integral), the
sphere scene's FEM force against it, the relaxation frequencies, the quick spectrum's table and bad input."""
import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coupling import api
from studies import spectrum
from coupling.scene import SceneError
from coupling.fields.interface import exact_sphere
from field_fem import units
from field_fem.sphere import SingleShellSphere, table3_sphere
from conftest import child_env

ROOT = Path(__file__).resolve().parent.parent
E0 = units.field_strength(1e5)


def test_exact_half_cell_force_is_the_integral_of_the_exact_traction():
    sphere = table3_sphere()
    t, w = np.polynomial.legendre.leggauss(24)
    theta, weight = np.pi / 4 * (t + 1), np.pi / 4 * w  # the hemisphere z > 0; f_z does not depend on phi
    normals = np.column_stack([np.sin(theta), 0 * theta, np.cos(theta)])
    f_z = sphere.traction(sphere.radius * normals)[:, 2]
    integral = 2 * np.pi * sphere.radius ** 2 * np.sum(weight * np.sin(theta) * f_z)
    assert sphere.force_z_half() == pytest.approx(integral, rel=1e-12)


def test_below_membrane_charging_the_sphere_is_an_insulator_that_the_field_squeezes():
    # Y -> 0: no field inside, the outside field tangential, 3/2 E0 sin(theta): f = -eps/4 |E_t|^2 n, so
    # F_z = -(9/32) pi a^2 eps_out E0^2 (compressive)
    sphere = table3_sphere(frequency=1.0)
    expected = -9 / 32 * np.pi * sphere.radius ** 2 * units.permittivity(80.0) * E0 ** 2
    assert sphere.force_z_half() == pytest.approx(expected, rel=1e-4)


def dielectric_sphere(frequency):
    """The Table 3 sphere without conductivities: every admittance i omega (eps or C), a frequency-free problem."""
    return SingleShellSphere(3.91, E0, units.complex_conductivity(0.0, 60.0, frequency),
                             units.complex_conductivity(0.0, 80.0, frequency), units.admittance(0.0, 10e-3, frequency),
                             units.permittivity(60.0), units.permittivity(80.0))


def test_far_above_every_relaxation_only_the_permittivities_and_the_capacitance_count():
    dielectric = dielectric_sphere(1e13).force_z_half()
    assert dielectric_sphere(1e3).force_z_half() == pytest.approx(dielectric, rel=1e-12)
    assert table3_sphere(frequency=1e13).force_z_half() == pytest.approx(dielectric, rel=1e-5)
    # C a / eps0 = 4400 against eps_in = 60: the membrane is shorted, and a sphere less polarisable than its medium
    # (eps_in = 60 < eps_out = 80) is squeezed again, as below the membrane's charging
    assert dielectric < 0


def test_the_sphere_force_changes_sign_between_the_two_regimes_near_the_membrane_charging_frequency():
    f_m = spectrum.relaxations(api.load_scene(ROOT / "scenes" / "sphere_field.toml"))["f_membrane_Hz"]
    assert f_m == pytest.approx(1 / (2 * math.pi * 3.91e-6 * 0.01 * (1 / 0.5 + 1 / 0.1)), rel=1e-12)
    forces = [table3_sphere(frequency=f).force_z_half() for f in (f_m / 10, f_m / 2, 2 * f_m, 10 * f_m)]
    assert forces[0] < forces[1] < 0 < forces[2] < forces[3]


def test_the_exact_sphere_tip_potential_charges_at_the_single_shell_frequency():
    # |[[Phi]]| at the pole = 1.5 E0 a / |1 + i omega tau_m| while the media conduct (f << f_outside)
    scales = spectrum.relaxations(api.load_scene(ROOT / "scenes" / "sphere_field.toml"))
    tip = np.array([[0.0, 0.0, 3.91]])
    rows = [{"part": "sphere", "status": "ok", "frequency_Hz": f,
             "tip_jump_V": float(abs(table3_sphere(frequency=f).jump(tip)[0]))} for f in spectrum.FREQUENCIES]
    assert rows[0]["tip_jump_V"] == pytest.approx(1.5 * E0 * 3.91, rel=1e-3)
    assert spectrum.charging_frequency(rows, "sphere", scales) == pytest.approx(scales["f_membrane_Hz"], rel=0.01)


def test_relaxations_of_the_table3_cell():
    r = spectrum.relaxations(api.load_scene(ROOT / "scenes" / "electrodeformation.toml"))
    assert r["f_membrane_Hz"] == pytest.approx(339e3, rel=2e-3)  # tau_m = 0.469 us
    assert r["f_outside_Hz"] == pytest.approx(0.05 / (2 * math.pi * 80 * units.VACUUM_PERMITTIVITY))
    assert r["f_electrodes_Hz"] == pytest.approx(5.53e3, rel=2e-3)  # 0.144 F/m^2 double layers, 20 um gap


@pytest.mark.parametrize("frequency", [1e5, 1e7])
def test_sphere_scene_fem_force_matches_the_exact_one(tmp_path, frequency):
    scene = api.load_scene(ROOT / "scenes" / "sphere_field.toml", [f"electric.frequency_Hz={frequency}",
                                                                   "output.surface_samples_per_element=0"])
    res = api.run(scene, tmp_path / "run")
    exact = exact_sphere(scene, res.final["load"]).force_z_half()
    # the scene's traction is 0.5-0.8 % off in L2 but patchy, so its resultant is closer: 0.001-0.055 % measured
    # over 10 kHz-100 MHz (docs/spectrum); 0.2 % leaves room for another mesh generator's version
    assert res.final["force_z_half_pN"] == pytest.approx(exact, rel=2e-3)


@pytest.fixture(scope="module")
def quick_spectrum(tmp_path_factory):
    out = tmp_path_factory.mktemp("spectrum")
    rows = spectrum.run_spectrum(out, (1e5, 1e7), quick=True, executor="serial", log=lambda line: None)
    return out, rows


def test_quick_spectrum_writes_every_column_and_a_plot(quick_spectrum):
    out, rows = quick_spectrum
    with (out / "spectrum.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert tuple(table[0]) == spectrum.COLUMNS
    assert [(r["part"], float(r["frequency_Hz"])) for r in table] == [
        (p, f) for p in spectrum.PARTS for f in (1e5, 1e7)]
    assert all(r["status"] == "ok" for r in table)
    assert (out / "spectrum.png").stat().st_size > 10_000 and (out / "spectrum.json").exists()


def test_quick_spectrum_is_physical(quick_spectrum):
    _, rows = quick_spectrum
    by = {(r["part"], r["frequency_Hz"]): r for r in rows}
    # above the membrane's charging the field stretches the cell along z, and the transmembrane potential falls
    high, low = by["coupled", 1e7], by["coupled", 1e5]
    assert high["deformation_index"] > low["deformation_index"] > 0
    assert high["force_z_half_pN"] > 0 and high["tip_jump_V"] < low["tip_jump_V"]
    # the quick spectrum's coarse P1 sphere (h = 1 um, straight cells) is off the exact force by -4.5 % at 0.1 MHz
    # and +12.9 % at 10 MHz (measured); test_the_sphere_force_converges_to_the_exact_one holds the FEM to the truth
    for f in (1e5, 1e7):
        assert abs(by["sphere", f]["force_z_half_pN"] / by["sphere", f]["exact_force_z_half_pN"] - 1) < 0.2


def test_bad_frequency_is_a_one_line_error_and_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "studies.spectrum", "--frequencies", "1e5,-3",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, env=child_env())
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["error: --frequencies = 100000.0,-3.0: must be positive finite "
                                                "numbers (Hz)"]


def test_bad_override_names_its_key_before_any_run(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "studies.refinement", "--only", "spectrum", "--set",
                           "field_mesh.membrane_size_um=-1", "--out", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, env=child_env())
    assert proc.returncode == 2 and "field_mesh.membrane_size_um = -1" in proc.stderr
    assert not (tmp_path / "spectrum").exists()


@pytest.mark.parametrize("override, option", [("electric.frequency_Hz=1e5", "--frequencies"),
                                              ("electric.voltage_V=2", "--voltage")])
def test_a_swept_key_cannot_be_set(tmp_path, override, option):
    with pytest.raises(SceneError, match=f"{option} sets"):
        spectrum.run_spectrum(tmp_path / "out", overrides=(override,), executor="serial")
    assert not (tmp_path / "out").exists()


def test_the_sphere_force_converges_to_the_exact_one(tmp_path):
    """The spectrum's sphere job at 10 MHz, P2 on curved cells, h = 1.0 and 0.7 um: the half-cell force is the
    exact single-shell one to 0.26 % and 0.13 % (measured), and the error falls at about second order (measured 2.0;
    (1/0.7)^1.5 asserted), as it must for a converging method (issue 22, item 23: (0.5, 1.5) was asserted)."""
    errors = []
    for h in (1.0, 0.7):
        job = spectrum.Job("sphere", 1e7, ("electric.frequency_Hz=10000000.0", "field_mesh.element='P2'",
                                           "field_mesh.geometry_order=2", f"field_mesh.membrane_size_um={h}",
                                           "output.surface_samples_per_element=0"), str(tmp_path / str(h)))
        r = spectrum.run_job(job)
        assert r["status"] == "ok", r
        errors.append(abs(r["force_z_half_pN"] / r["exact_force_z_half_pN"] - 1))
    assert errors[0] < 5e-3 and errors[1] < 2.5e-3
    assert errors[0] / errors[1] > (1 / 0.7) ** 1.5
