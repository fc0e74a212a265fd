"""studies.crosscheck: two membrane files of one surface compared point by point; bad files are one-line errors."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studies.crosscheck import COLUMNS, compare, read_membrane, sample_areas
from shell_iga.geometry import sphere_octant
from shell_iga.quadrature import gauss_quadrature

ROOT = Path(__file__).resolve().parent.parent


def _write(path, surface, traction=lambda x: np.stack([0 * x[:, 0], x[:, 1], x[:, 2] ** 2], 1), n_gauss=None):
    q = gauss_quadrature(surface, n_gauss)
    x, xu, xv = surface.derivatives(q.uv[:, 0], q.uv[:, 1])[:3]
    n = np.cross(xu, xv)
    n /= np.linalg.norm(n, axis=1)[:, None]
    table = np.column_stack([x, n, x[:, 2], -x[:, 1], traction(x)])
    np.savetxt(path, table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.12g")
    return path


def test_areas_add_up_to_the_octant_and_the_force_to_its_integral(tmp_path):
    surface = sphere_octant(2.0, 2, 12)
    m = read_membrane(_write(tmp_path / "a.csv", surface))
    w = sample_areas(m["points"], m["normals"])
    assert abs(w.sum() - np.pi * 2.0 ** 2 / 2) < 2e-3 * np.pi * 2.0 ** 2 / 2  # an eighth of 4 pi r^2
    # a smooth field sampled on two different point sets of one surface: the interpolation error is small
    b = read_membrane(_write(tmp_path / "b.csv", surface, n_gauss=5))
    result = compare(m, b, 0.02)
    assert result["traction_rel_l2"] < 1e-3 and result["jump_rel_l2"] < 1e-3
    assert abs(result["force_z_half_pN"][0] - result["force_z_half_pN"][1]) < 1e-3 * abs(result["force_z_half_pN"][0])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "studies.crosscheck", *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT)


def test_cli_writes_json_and_png(tmp_path):
    a = _write(tmp_path / "a.csv", sphere_octant(2.0, 2, 10))
    out = _cli(a, a, "--out", tmp_path / "cc")
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "cc" / "crosscheck.json").read_text())
    assert result["traction_rel_l2"] < 1e-12 and (tmp_path / "cc" / "crosscheck.png").stat().st_size > 1000


def test_cli_measures_a_known_difference_and_names_both_files(tmp_path):
    """f_A = e_z and f_B = (1 + 0.3 cos^2 theta) e_z on the sphere octant of radius R: by the integrals over the
    octant (dA = R^2 dOmega, mu = cos theta), |f_B - f_A| / |f_A| = 0.3 sqrt(int mu^4 / int 1) = 0.3 / sqrt 5 and
    the half-cell forces are 4 R^2 pi/2 and 4 R^2 (pi/2) (1 + 0.3 / 3). The area weights must be right for both."""
    surface = sphere_octant(2.0, 2, 10)
    a = _write(tmp_path / "a.csv", surface, traction=lambda x: np.stack([0 * x[:, 0], 0 * x[:, 0], 1 + 0 * x[:, 0]], 1))
    b = _write(tmp_path / "b.csv", surface,
               traction=lambda x: np.stack([0 * x[:, 0], 0 * x[:, 0], 1 + 0.3 * (x[:, 2] / 2.0) ** 2], 1))
    out = _cli(a, b, "--out", tmp_path / "cc")
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "cc" / "crosscheck.json").read_text())
    assert result["traction_rel_l2"] == pytest.approx(0.3 / np.sqrt(5), rel=5e-4)  # measured 8e-5 off
    assert result["force_z_half_pN"] == pytest.approx([2 * np.pi * 4, 2 * np.pi * 4 * 1.1], rel=5e-4)
    assert result["jump_rel_l2"] < 1e-12  # the same jump column in both
    assert out.stdout.splitlines()[:2] == [f"A: {a} (a membrane file)", f"B: {b} (a membrane file)"]


def test_a_run_folder_is_labelled_with_its_field_method(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    _write(folder / "membrane_001.csv", sphere_octant(2.0, 2, 8))
    (folder / "results.json").write_text(json.dumps({"scene": {"electric": {"method": "iga"}}}))
    assert read_membrane(folder)["label"] == f"{folder / 'membrane_001.csv'} (IGA)"


@pytest.mark.parametrize("damage, message", [
    (lambda t: t.replace("fz_Pa", "fq_Pa"), "missing columns fz_Pa"),
    (lambda t: "\n".join(line if i != 3 else ",".join(line.split(",")[:8] + ["nan"] + line.split(",")[9:])
                          for i, line in enumerate(t.splitlines())) + "\n", "NaN"),
])
def test_bad_files_are_one_line_errors(tmp_path, damage, message):
    a = _write(tmp_path / "a.csv", sphere_octant(2.0, 2, 8))
    bad = tmp_path / "bad.csv"
    bad.write_text(damage(a.read_text()))
    out = _cli(a, bad)
    assert out.returncode == 2 and message in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_points_off_the_other_surface_are_refused(tmp_path):
    a = _write(tmp_path / "a.csv", sphere_octant(2.0, 2, 8))
    b = _write(tmp_path / "b.csv", sphere_octant(2.1, 2, 8))
    out = _cli(a, b)
    assert out.returncode == 2 and "off this surface" in out.stderr


def test_relative_l2_of_a_uniform_relative_change_is_that_change_for_scalars_vectors_and_complex_samples():
    from coupling.membrane_norms import relative_l2

    rng = np.random.default_rng(0)
    area = rng.uniform(0.5, 2.0, 50)
    for sample in (rng.normal(size=50), rng.normal(size=(50, 3)), rng.normal(size=50) + 1j * rng.normal(size=50)):
        assert relative_l2(area, 1.1 * sample, sample) == pytest.approx(0.1, rel=1e-12)
        assert relative_l2(area, sample, sample) == 0.0


def test_relative_l2_weights_each_sample_by_its_area():
    """Two unit samples, the first doubled: the difference (1, 0) over the reference (1, 1) is sqrt(w1 / (w1 + w2))
    (unweighted it would be sqrt(1/2) whatever the areas)."""
    from coupling.membrane_norms import relative_l2

    ref, other = np.array([1.0, 1.0]), np.array([2.0, 1.0])
    assert relative_l2(np.array([1.0, 3.0]), other, ref) == pytest.approx(0.5, rel=1e-14)
    assert relative_l2(np.array([3.0, 1.0]), other, ref) == pytest.approx(np.sqrt(0.75), rel=1e-14)
    vectors = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert relative_l2(np.array([1.0, 3.0]), vectors * [[2.0], [1.0]], vectors) == pytest.approx(0.5, rel=1e-14)
