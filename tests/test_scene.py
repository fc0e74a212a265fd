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
    assert s["discretization"] == {"method": "iga", "fem_elements_per_edge": None, "fem_tip_grading": None, "degree": 3, "ctrl_per_dir": 10,
                                   "grading_ratio": [32, 64], "grade_toward": "z_tip",
                                   "grading_ctrl": 10}
    assert s["tweezers"]["force_pN"] == 200.0 and s["tweezers"]["steps"] == 16
    assert s["tweezers"]["contact"] == "traction"
    assert "electric" not in s and "field_mesh" not in s


def test_overrides_apply_after_validation():
    s = load_scene(TWEEZERS, ["discretization.degree=4", "discretization.ctrl_per_dir=32",
                              "discretization.grading_ratio=1"])
    assert s["discretization"] == {"method": "iga", "fem_elements_per_edge": None, "fem_tip_grading": None, "degree": 4, "ctrl_per_dir": 32,
                                   "grading_ratio": 1, "grade_toward": "z_tip",
                                   "grading_ctrl": 10}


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
    ("discretization.grading_ratio=0.5", "discretization.grading_ratio"),
    ("discretization.grading_ratio=[2, 3, 4]", "discretization.grading_ratio"),
    ("discretization.grading_ratio='steep'", "discretization.grading_ratio"),
    ("discretization.grade_toward='north'", "discretization.grade_toward"),
])
def test_bad_input_names_the_key(override, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(TWEEZERS, [override])


@pytest.mark.parametrize("ratio, toward, grading", [
    ("8", "z_tip", ((8.0, 1), (8.0, 1))), ("[4, 32]", "z_tip", ((4.0, 1), (32.0, 1))),
    ("8", "rim", ((8.0, 1), (1.0, 1))), ("[8, 1]", "pole", ((8.0, 0), (1.0, 1))), ("1", "z_tip", ((1.0, 1),) * 2)])
def test_grading_keys_give_the_knot_grading(ratio, toward, grading):
    from coupling.model import knot_grading
    from coupling.scene import Scene

    s = load_scene(TWEEZERS, [f"discretization.grading_ratio={ratio}", f"discretization.grade_toward='{toward}'"])
    assert knot_grading(Scene.of(s).discretization) == grading


def test_a_v_ratio_where_only_u_is_graded_is_an_error():
    with pytest.raises(SceneError, match=r"discretization\.grading_ratio = \[4, 8\]: grade_toward = 'rim'"):
        load_scene(TWEEZERS, ["discretization.grading_ratio=[4, 8]", "discretization.grade_toward='rim'"])


def test_mistyped_effect_is_an_error():
    with pytest.raises(SceneError, match="scene.effects"):
        resolve({"scene": {"name": "x", "effects": ["membrane", "tweezer"]}})


@pytest.mark.parametrize("override, key", [
    ("tweezers.force_pN=-1", "tweezers.force_pN"),
    ("nonsense.key=1", "nonsense"),
    ("material.L0_nm=170", "material.L0_nm"),
    ("discretization.degree=1", "discretization.degree"),
    ("discretization.ctrl_per_dir=3", "discretization.ctrl_per_dir"),
    ("discretization.grading_ratio=0", "discretization.grading_ratio"),
])
def test_cli_bad_input_one_line_exit_2(override, key, tmp_path):
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(TWEEZERS), "--set", override,
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in out.stderr


ELECTRO = ROOT / "scenes" / "electrodeformation.toml"


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
@pytest.mark.parametrize("key", ["tweezers.force_pN", "tweezers.contact_diameter_um", "material.kc_kBT",
                                 "geometry.radius_um", "solver.tolerance"])
def test_every_float_key_refuses_inf_and_nan_by_name(key, value):
    with pytest.raises(SceneError, match=rf"^{key.replace('.', '[.]')} = .*: must be a finite number$"):
        load_scene(TWEEZERS, [f"{key}={value}"])


def test_a_list_of_floats_refuses_inf():
    with pytest.raises(SceneError, match=r"^field_mesh\.box_um = .*finite"):
        load_scene(ELECTRO, ["field_mesh.box_um=[25.0, inf, 10.0]"])


def test_L0_message_is_in_the_keys_own_unit():
    with pytest.raises(SceneError) as caught:
        load_scene(TWEEZERS, ["material.L0_nm=300"])
    # set 1's L_max is 166.1 nm (Table 2); the key is in nm, so is the message
    assert str(caught.value) == "material.L0_nm = 300: L0 must be below Lmax (Lmax = 166.1 nm in set1)"


def test_an_unreadable_set_value_says_it_is_not_toml():
    with pytest.raises(SceneError, match=r"not valid TOML.*quote strings"):
        load_scene(TWEEZERS, ["scene.effects=[membrane,tweezers]"])
    # a lone bare word stays a string, as before
    assert load_scene(ELECTRO, ["field_mesh.element=P1"])["field_mesh"]["element"] == "P1"


@pytest.mark.parametrize("overrides, key", [
    # issue 11, item 6: passed the scene check, then raised in ElectricalParameters
    (["electric.membrane_C_F_per_m2=0"], "electric.membrane_C_F_per_m2"),
    # issue 11, item 6: was retried silently at 0.8 and 0.64 times the size
    (["field_mesh.membrane_size_um=5.0", "field_mesh.max_size_um=4.0"], "field_mesh.membrane_size_um"),
])
def test_electric_relations_are_checked_by_the_scene(overrides, key):
    with pytest.raises(SceneError, match=rf"^{key.replace('.', '[.]')} = "):
        load_scene(ELECTRO, overrides)


def test_a_conducting_membrane_without_capacitance_is_valid():
    e = load_scene(ELECTRO, ["electric.membrane_C_F_per_m2=0", "electric.membrane_G_S_per_m2=1.0"])["electric"]
    assert e["membrane_C_F_per_m2"] == 0 and e["membrane_G_S_per_m2"] == 1.0


# ---- keys checked per method (issue 23, item 3): a key the scene's method or acceleration does not read ----
SCENES = ROOT / "scenes"


@pytest.mark.parametrize("scene, override, message", [
    ("sphere_field_iga.toml", "field_mesh.element=P1",
     "field_mesh.element = 'P1': read only with electric.method = 'fem' (this scene's is 'iga')"),
    ("electrodeformation_iga.toml", "field_mesh.motion=move",
     "field_mesh.motion = 'move': read only with electric.method = 'fem' (this scene's is 'iga')"),
    ("sphere_field.toml", "field_iga.degree=4",
     "field_iga.degree = 4: read only with electric.method = 'iga' (this scene's is 'fem')"),
    ("electrodeformation.toml", "coupling.acceleration=aitken",  # the file leaves reuse unset: no complaint
     None),
])
def test_a_key_the_method_does_not_read_is_an_error(scene, override, message):
    if message is None:
        assert "reuse" not in load_scene(SCENES / scene, [override])["coupling"]
        return
    with pytest.raises(SceneError) as caught:
        load_scene(SCENES / scene, [override])
    assert str(caught.value) == message


def test_reuse_under_aitken_is_an_error():
    with pytest.raises(SceneError) as caught:
        load_scene(ELECTRO, ["coupling.acceleration=aitken", "coupling.reuse=3"])
    assert str(caught.value) == "coupling.reuse = 3: read only with coupling.acceleration = 'iqn-ils' (this scene's " \
                                "is 'aitken')"


def test_a_fem_scene_switched_to_iga_names_its_first_fem_key():
    # the scene file's own mesh keys are what the IGA field would ignore: the twin *_iga.toml is the IGA scene
    with pytest.raises(SceneError, match=r"^field_mesh\.membrane_size_um = 0\.4: read only with electric\.method"):
        load_scene(SCENES / "rbc_field.toml", ["electric.method=iga"])


@pytest.mark.parametrize("scene, override, key", [
    ("sphere_field_iga.toml", "field_mesh.membrane_size_um=0.3", "field_mesh.membrane_size_um"),
    ("rbc_field.toml", "field_iga.elements_uv=6", "field_iga.elements_uv"),
    ("electrodeformation.toml", "coupling.acceleration=none", None),
])
def test_cli_key_of_another_method_one_line_exit_2(scene, override, key, tmp_path):
    extra = ["--set", "coupling.reuse=1"] if key is None else []
    key = key or "coupling.reuse"
    out = subprocess.run([sys.executable, "-m", "coupling.run", str(SCENES / scene), "--set", override, *extra,
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].count(key) == 1 and "read only with" in lines[0], out.stderr
    assert not (tmp_path / "results.json").exists()


@pytest.mark.parametrize("name", ["sphere_field", "rbc_field", "electrodeformation", "electrodeformation_fem_shell"])
def test_iga_twin_scenes_share_every_key_but_the_methods_own(name):
    fem, iga = load_scene(SCENES / f"{name}.toml"), load_scene(SCENES / f"{name}_iga.toml")
    assert "field_iga" not in fem and set(iga["field_mesh"]) == {"box_um"}  # each resolves only what its method reads
    assert fem["electric"]["method"] == "fem" and iga["electric"]["method"] == "iga"
    for s in (fem, iga):
        s["electric"].pop("method"), s.pop("scene"), s.pop("field_iga", None)
    fem["field_mesh"] = {"box_um": fem["field_mesh"]["box_um"]}
    assert fem == iga


@pytest.mark.parametrize("name", ["sphere_field_iga", "electrodeformation_iga", "electrodeformation_fem_shell_iga"])
def test_resolved_iga_scene_is_valid_input(name):
    s = load_scene(SCENES / f"{name}.toml")
    assert resolve(s) == s


# ---- the typed scene (issue 23, item 2) ----
@pytest.mark.parametrize("name", sorted(p.name for p in SCENES.glob("*.toml")))
def test_typed_scene_holds_every_resolved_value(name):
    import dataclasses

    from coupling.scene import SCHEMA, SECTIONS, Scene

    resolved = load_scene(SCENES / name)
    typed = Scene.of(resolved)
    assert [f.name for f in dataclasses.fields(typed)][3:-1] == list(SECTIONS) == [s for s in SCHEMA if s != "scene"]
    assert typed.name == resolved["scene"]["name"] and typed.effects == set(resolved["scene"]["effects"])
    for section, cls in SECTIONS.items():
        assert [f.name for f in dataclasses.fields(cls)] == list(SCHEMA[section])
        part = getattr(typed, section)
        assert (part is None) == (section not in resolved)
        for key in SCHEMA[section] if part is not None else ():
            value = resolved[section].get(key)
            assert getattr(part, key) == (tuple(value) if isinstance(value, list) else value), (section, key)


def test_typed_scene_is_frozen_and_says_none_for_what_is_not_read():
    import dataclasses

    from coupling.scene import Scene

    iga = Scene.of(load_scene(SCENES / "electrodeformation_iga.toml", ["coupling.acceleration=aitken"]))
    assert iga.field_mesh.box_um == (25.0, 25.0, 10.0) and iga.field_mesh.element is None
    assert iga.field_iga.degree == 3 and iga.coupling.reuse is None and iga.tweezers is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        iga.electric.voltage_V = 3.0
    assert hash(iga.discretization) == hash(Scene.of(load_scene(ELECTRO)).discretization)


@pytest.mark.parametrize("name", ["optical_tweezers.toml", "electrodeformation.toml"])
def test_a_run_handed_the_typed_scene_records_the_resolved_dict_that_resume_compares(name, tmp_path):
    """results.json keeps the scene as resolved whichever form a run is handed: a resume resolves the stored scene
    again and must find it unchanged (coupling.run_folder.resume_scene), and the readers of a Scene and of its
    dict are the same reads (one scene, two forms)."""
    import json

    from coupling.budget import shell_estimate
    from coupling.materials import parameter_set
    from coupling.outputs import RunOutput
    from coupling.run_folder import resume_scene
    from coupling.scene import Scene
    from coupling.stops import total_steps

    resolved = load_scene(SCENES / name, ["material.persistence_nm=9.0", "discretization.ctrl_per_dir=12"])
    scene = Scene.of(resolved)
    try:
        RunOutput(tmp_path, scene).flush()
    finally:
        RunOutput.active = None
    stored = json.loads((tmp_path / "results.json").read_text())["scene"]
    assert stored == resolved and resume_scene(tmp_path, None, []) == (resolved, {})
    load = resolved.get("tweezers") or resolved["electric"]
    assert total_steps(scene) == total_steps(resolved) == load["steps"]
    assert shell_estimate(scene) == shell_estimate(resolved) and shell_estimate(scene)[0] == 3 * 12 ** 2
    assert parameter_set(scene.material) == parameter_set(resolved["material"])
    assert parameter_set(scene.material).p == pytest.approx(9.0e-3)  # the override, in um
