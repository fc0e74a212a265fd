"""Scene validation: every bad input is a one-line error naming the key, with exit code 2."""
import subprocess
import sys
from pathlib import Path

import pytest

from coupling.scene import SceneError, load_scene, resolve

ROOT = Path(__file__).resolve().parent.parent
TWEEZERS = ROOT / "scenes" / "optical_tweezers.toml"


def test_tweezers_scene_resolves_with_defaults():
    s = load_scene(TWEEZERS)
    assert s["scene"]["effects"] == ["membrane", "area", "bending", "volume", "tweezers"]
    assert s["discretization"] == {"degree": 3, "ctrl_per_dir": 24}
    assert s["tweezers"]["force_pN"] == 200.0 and s["tweezers"]["steps"] == 16
    assert "electric" not in s and "field_mesh" not in s


def test_overrides_apply_after_validation():
    s = load_scene(TWEEZERS, ["discretization.degree=4", "discretization.ctrl_per_dir=32"])
    assert s["discretization"] == {"degree": 4, "ctrl_per_dir": 32}


def test_resolved_scene_is_valid_input():
    s = load_scene(TWEEZERS)
    assert resolve(s) == s


@pytest.mark.parametrize("override, key", [
    ("tweezers.force_pN=-5", "tweezers.force_pN"),
    ("tweezers.forse_pN=5", "tweezers.forse_pN"),
    ("material.L0_nm=200", "material.L0_nm"),
    ("discretization.degree=1", "discretization.degree"),
    ("discretization.ctrl_per_dir=3", "discretization.ctrl_per_dir"),
    ("electric.voltage_V=2", "electric.voltage_V"),
    ("material.parameter_set='set9'", "material.parameter_set"),
    ("discretization.degree=2.5", "discretization.degree"),
])
def test_bad_input_names_the_key(override, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(TWEEZERS, [override])


def test_mistyped_effect_is_an_error():
    with pytest.raises(SceneError, match="scene.effects"):
        resolve({"scene": {"name": "x", "effects": ["membrane", "tweezer"]}})


@pytest.mark.parametrize("override, key", [
    ("tweezers.force_pN=-1", "tweezers.force_pN"),
    ("nonsense.key=1", "nonsense"),
    ("material.L0_nm=170", "material.L0_nm"),
    ("discretization.degree=1", "discretization.degree"),
    ("discretization.ctrl_per_dir=3", "discretization.ctrl_per_dir"),
])
def test_cli_bad_input_one_line_exit_2(override, key, tmp_path):
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(TWEEZERS), "--set", override,
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in out.stderr
