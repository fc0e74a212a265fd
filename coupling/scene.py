"""Scenes: one TOML format for every experiment; the listed effects decide which keys exist and what is built.

A scene names its effects (`membrane`, `area`, `bending`, `volume`, `tweezers`, `electric`). Each key below belongs to
one section and is read by the effects named beside it, and some only under one setting (`when`: the field method's
sections, IQN-ILS's reuse); a key that no listed effect or the scene's setting does not read, an unknown key or a
value out of range is a `SceneError` whose one-line message names the key and the value.
"""
from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any, Callable

from coupling.errors import SceneError  # here for its users: a scene's error (materials, measured raise it too)

EFFECTS = ("membrane", "area", "bending", "volume", "tweezers", "electric")
MECHANICS = ("membrane", "area", "bending", "volume")
ANY = EFFECTS  # read whatever the scene lists


@dataclass(frozen=True)
class Key:
    kind: type | tuple[type, ...]
    default: Any
    effects: tuple[str, ...] = ANY
    check: Callable[[Any], str | None] | None = None  # returns a complaint or None
    when: tuple[str, tuple] | None = None  # ("section.key", values): read only while that setting has one of them


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _at_least(n):
    return lambda v: None if v >= n else f"must be >= {n}"


def _one_of(*options):
    return lambda v: None if v in options else f"must be one of {', '.join(map(str, options))}"


# where a grading points: (toward) of u, v in shell_iga.nurbs.graded_breaks, None for a uniform direction;
# contact_edge: equal spans over the bead contact's edge in u and v (shell_iga.nurbs.EdgeGrading), the tweezers' own;
# contact_knot: the patch polar about the bead axis, the contact edge a C1 knot line (C0 for tweezers.contact =
# hinged), u graded away from it
# (shell_iga.bead_patch.EDGE_ZONE; the rigid contact's; grading_ratio is not read)
GRADE_TOWARD = {"z_tip": (1, 1), "rim": (1, None), "pole": (0, None), "contact_edge": (None, None),
                "contact_knot": (None, None)}


def _grading_ratio(v):
    ratios = v if isinstance(v, list) else [v]
    if len(ratios) not in (1, 2) or any(isinstance(r, bool) or not isinstance(r, (int, float)) or not r >= 1
                                        for r in ratios):
        return "must be a number >= 1 or a pair [u, v] of them"
    return None


def _box(v):
    if len(v) != 3 or any(not isinstance(c, (int, float)) or c <= 0 for c in v):
        return "must be three positive lengths [Lx, Ly, Lz]"
    return None


_ELECTRIC = ("electric",)
_MECH = MECHANICS + ("tweezers",)
_NUM = (int, float)
_FEM = ("electric.method", ("fem",))  # read by the gmsh + dolfinx field only
_IGA = ("electric.method", ("iga",))  # read by the IGA field only
_IQN = ("coupling.acceleration", ("iqn-ils",))

SCHEMA: dict[str, dict[str, Key]] = {
    "scene": {
        "name": Key(str, None),
        "effects": Key(list, None),
        "description": Key(str, ""),
    },
    "geometry": {
        "shape": Key(str, "rbc", check=_one_of("rbc", "sphere")),
        "radius_um": Key(_NUM, 3.91, check=_positive),
    },
    "discretization": {
        # the membrane's discretisation: the IGA shell (shell_iga: degree, ctrl_per_dir, grading) or the rotation-free
        # triangle shell (shell_fem: fem_elements_per_edge), the same membrane law and loads; under fem with the IGA
        # field, degree and ctrl_per_dir (its largest net) are the NURBS fit's of the nodes (coupling.fields.fitted)
        "method": Key(str, "iga", check=_one_of("iga", "fem")),
        # fem: the octant's three edges cut into n, n^2 linear triangles, (n + 1)(n + 2) / 2 nodes; unset: FEM_EDGE
        "fem_elements_per_edge": Key(int, None, _MECH, _at_least(2)),
        # fem: triangles at the bead tip this many times smaller than on the uniform grid (shell_fem.mesh.tip_graded)
        "fem_tip_grading": Key(_NUM, None, _MECH, _at_least(1)),
        "degree": Key(int, 3, check=_at_least(2)),
        "ctrl_per_dir": Key(int, 24, check=_at_least(3)),
        # knot spans in geometric progression: the span at the graded end `grading_ratio` times shorter than the
        # span at the other end (1: uniform); a number, or [u, v] for the two directions
        "grading_ratio": Key((int, float, list), 1.0, check=_grading_ratio),
        # z_tip: u toward the rim and v toward the plane y = 0, i.e. toward the point where the z axis (beads,
        # field) pierces the membrane; rim / pole: u only
        "grade_toward": Key(str, "z_tip", check=_one_of(*GRADE_TOWARD)),
        # the net (control points per direction) grading_ratio is meant for: a finer net keeps that net's smallest
        # span and lowers the ratio (0: the ratio applies to ctrl_per_dir itself); see coupling.model.knot_grading.
        # Not read by grade_toward = contact_edge or contact_knot, whose contact zone refines with the net
        "grading_ctrl": Key(int, 0, check=_non_negative),
    },
    "material": {
        "parameter_set": Key(str, "set1", MECHANICS, _one_of("set1", "set2", "set3", "set4")),
        # Overrides of single Table 2 entries (studies, hard cases); unset means the set's value.
        "Lmax_nm": Key(_NUM, None, MECHANICS, _positive),
        "L0_nm": Key(_NUM, None, MECHANICS, _positive),
        "persistence_nm": Key(_NUM, None, MECHANICS, _positive),
        "temperature_K": Key(_NUM, None, MECHANICS, _positive),
        "kc_kBT": Key(_NUM, None, ("bending",), _non_negative),
        "kg_over_kc": Key(_NUM, None, ("bending",)),
        "ks_Atp_kBT": Key(_NUM, None, ("area",), _non_negative),
        "kv_V_kBT": Key(_NUM, None, ("volume",), _non_negative),
        # 3/2: each spectrin link shared by two triangles (stress-free, Fedosov's C_q); 3: eq. 20 read literally.
        "links_per_triangle": Key(_NUM, 1.5, ("membrane",), _one_of(1.5, 3, 3.0)),
    },
    "tweezers": {
        "force_pN": Key(_NUM, 200.0, ("tweezers",), _non_negative),
        "steps": Key(int, 16, ("tweezers",), _at_least(1)),
        "contact_diameter_um": Key(_NUM, 1.1, ("tweezers",), _positive),
        # traction: the paper's dead load, uniform per reference area on the contact region; rigid: the membrane
        # glued to a rigid bead, the contact region moving as one body (shell_iga.bead); hinged: glued the same, on
        # grade_toward = contact_knot's patch with a C0 edge, the membrane free to turn about the contact edge
        "contact": Key(str, "traction", ("tweezers",), _one_of("traction", "rigid", "hinged")),
    },
    "electric": {
        "applied": Key(str, "electrodes", _ELECTRIC, _one_of("electrodes", "uniform")),
        "voltage_V": Key(_NUM, 2.0, _ELECTRIC, _non_negative),
        "field_V_per_m": Key(_NUM, 1e5, _ELECTRIC, _non_negative),
        "steps": Key(int, 16, _ELECTRIC, _at_least(1)),
        "frequency_Hz": Key(_NUM, 5e5, _ELECTRIC, _positive),
        "sigma_in_S_per_m": Key(_NUM, 0.5, _ELECTRIC, _positive),
        "eps_in": Key(_NUM, 60.0, _ELECTRIC, _positive),
        "sigma_out_S_per_m": Key(_NUM, 0.05, _ELECTRIC, _positive),
        "eps_out": Key(_NUM, 80.0, _ELECTRIC, _positive),
        "membrane_C_F_per_m2": Key(_NUM, 0.01, _ELECTRIC, _non_negative),
        "membrane_G_S_per_m2": Key(_NUM, 0.0, _ELECTRIC, _non_negative),
        "electrode_C_F_per_m2": Key(_NUM, 0.144, _ELECTRIC, _non_negative),
        "electrode_G_S_per_m2": Key(_NUM, 0.0, _ELECTRIC, _non_negative),
        # the electrical method: dolfinx FEM on a gmsh mesh, or IGA on NURBS patches sharing the membrane patch
        "method": Key(str, "fem", _ELECTRIC, _one_of("fem", "iga")),
    },
    # The FEM field's mesh (electric.method = "fem"); its box_um is the IGA field's box too
    "field_mesh": {
        "box_um": Key(list, [25.0, 25.0, 10.0], _ELECTRIC, _box),
        "membrane_size_um": Key(_NUM, 0.5, _ELECTRIC, _positive, when=_FEM),
        "growth": Key(_NUM, 0.3, _ELECTRIC, _positive, when=_FEM),
        "max_size_um": Key(_NUM, 4.0, _ELECTRIC, _positive, when=_FEM),
        "element": Key(str, "P2", _ELECTRIC, _one_of("P1", "P2"), when=_FEM),
        "geometry_order": Key(int, 2, _ELECTRIC, _one_of(1, 2), when=_FEM),
        "solver": Key(str, "gamg", _ELECTRIC, _one_of("gamg", "mumps", "kept-lu"), when=_FEM),
        # remesh: gmsh for every surface; move: move the last gmsh mesh with the membrane while it stays good, i.e.
        # its worst cell keeps remesh_quality of its gmsh quality and no membrane edge stretches by remesh_stretch
        "motion": Key(str, "remesh", _ELECTRIC, _one_of("remesh", "move"), when=_FEM),
        "remesh_quality": Key(_NUM, 0.5, _ELECTRIC, lambda v: None if 0 < v < 1 else "must lie in (0, 1)",
                              when=_FEM),
        "remesh_stretch": Key(_NUM, 1.3, _ELECTRIC, lambda v: None if v > 1 else "must be > 1", when=_FEM),
    },
    # Resolution of the IGA field (electric.method = "iga"): degree and elements per direction of each patch family
    "field_iga": {
        "degree": Key(int, 3, _ELECTRIC, _at_least(2), when=_IGA),
        "elements_uv": Key(int, 8, _ELECTRIC, _at_least(1), when=_IGA),  # u and v, both patches
        "elements_interior": Key(int, 3, _ELECTRIC, _at_least(1), when=_IGA),  # w: cell centre -> membrane
        "elements_offset": Key(int, 2, _ELECTRIC, _at_least(1), when=_IGA),  # w: membrane -> its normal offset
        "elements_near": Key(int, 3, _ELECTRIC, _at_least(1), when=_IGA),  # w: offset -> intermediate surface
        "elements_far": Key(int, 3, _ELECTRIC, _at_least(1), when=_IGA),  # w: intermediate surface -> box
        # last / first element length toward the box, and from the membrane to the intermediate surface
        "far_ratio": Key(_NUM, 3.0, _ELECTRIC, _positive, when=_IGA),
        "near_ratio": Key(_NUM, 1.0, _ELECTRIC, _positive, when=_IGA),
        # unset: halfway from the membrane to the nearest face; 0.15 of the membrane -> intermediate gap
        "intermediate_radius_um": Key(_NUM, None, _ELECTRIC, _positive, when=_IGA),
        "offset_um": Key(_NUM, None, _ELECTRIC, _positive, when=_IGA),
    },
    "coupling": {
        "tolerance": Key(_NUM, 1e-3, _ELECTRIC, _positive),
        "max_iterations": Key(int, 12, _ELECTRIC, _at_least(1)),
        # coupling.acceleration (none: Algorithm 1 exactly as printed); reuse: converged voltage steps whose
        # quasi-Newton secants IQN-ILS keeps
        "acceleration": Key(str, "iqn-ils", _ELECTRIC, _one_of("iqn-ils", "aitken", "none")),
        "reuse": Key(int, 2, _ELECTRIC, _non_negative, when=_IQN),
        # the shell solve carries the field's stiffness along the shell's softest mode (coupling.stabilisation)
        "stabilisation": Key(bool, True, _ELECTRIC),
        # probe the spring's stiffness only where |mu_1| < probe_below |l predicted| (coupling.stabilisation.
        # PROBE_BELOW); 0: at every step
        "probe_below": Key(_NUM, 0.0, _ELECTRIC, _non_negative),
    },
    "output": {
        # points per knot span and direction of the ParaView surfaces (0: none); see coupling.surfaces.SurfaceWriter
        "surface_samples_per_element": Key(int, 2, ANY, _non_negative),
        # measured diameters to overlay on diameters.png: CSV with columns load (pN or V), axial_um and optionally
        # transverse_um, axial_sd_um, transverse_sd_um; '#' lines are comments. "" for none.
        "measured_csv": Key(str, "", _MECH + _ELECTRIC),
    },
    "solver": {
        "tolerance": Key(_NUM, 1e-8, _MECH, _positive),
        "max_iterations": Key(int, 30, _MECH, _at_least(1)),
        "max_cuts": Key(int, 8, _MECH, _non_negative),
        # past a limit point of the tweezers' load path (coupling.mechanics.limit_point): jump to the energy's
        # minimiser at the next target and go on, or stop there
        "limit_points": Key(str, "jump", _MECH, _one_of("jump", "stop")),
        # where Newton fails in the coupled run's shell solve: pseudo-transient continuation (the membrane relaxing
        # in the fluid) or the residual homotopy r(a) = (1 - t) r(a0)
        "fallback": Key(str, "pseudo-transient", _ELECTRIC, _one_of("pseudo-transient", "homotopy")),
    },
}


def _complain(key: str, value: Any, why: str) -> SceneError:
    return SceneError(f"{key} = {value!r}: {why}")


_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.+-]*")
_NUMBER_WITH_UNIT = re.compile(r"(?P<number>[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)\s*[A-Za-zµ/%][A-Za-z0-9µ/%^*.]*")


def parse_override(text: str) -> tuple[str, str, Any]:
    """`section.key=value` with value in TOML syntax; a lone bare word (`P1`, `move`) is taken as a string, but
    anything else TOML cannot read is an error: `[membrane,tweezers]` would otherwise become one string."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise SceneError(f"--set {text!r}: expected section.key=value")
    path, raw = text.split("=", 1)
    section, key = path.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as err:
        if number := _NUMBER_WITH_UNIT.fullmatch(raw.strip()):
            raise SceneError(f"--set {text!r}: a number takes no unit here, the key's name gives it: "
                             f"{path.strip()}={number['number']}") from None
        if not _BARE_WORD.fullmatch(raw.strip()):
            raise SceneError(f"--set {text!r}: the value is not valid TOML ({err}); quote strings, "
                             "e.g. ['membrane', 'tweezers']") from None
        value = raw.strip()
    return section, key, value


def resolve(raw: dict, overrides: list[str] = ()) -> dict:
    """Validate a raw scene (plus `--set` overrides) and fill defaults; returns a plain nested dict."""
    raw = copy.deepcopy(raw)
    for text in overrides:
        section, key, value = parse_override(text)
        raw.setdefault(section, {})[key] = value

    head = raw.get("scene", {})
    effects = head.get("effects")
    if not raw:
        raise SceneError("the scene is empty: it needs a [scene] table with a name and its effects, e.g. "
                         "name = \"mine\", effects = [\"membrane\", \"tweezers\"] (see scenes/)")
    if effects is None:
        raise _complain("scene.effects", "(missing)", f"a scene lists its effects, some of {', '.join(EFFECTS)}")
    if not isinstance(effects, list) or not effects:
        raise _complain("scene.effects", effects, "must list at least one effect")
    for e in effects:
        if e not in EFFECTS:
            raise _complain("scene.effects", e, f"unknown effect (known: {', '.join(EFFECTS)})")
    if not isinstance(head.get("name"), str):
        raise _complain("scene.name", head.get("name"), "must be a string")
    if "tweezers" in effects and "electric" in effects:
        raise _complain("scene.effects", effects, "tweezers and electric together are not a supported experiment")
    if ("tweezers" in effects) and not set(MECHANICS) & set(effects):
        raise _complain("scene.effects", effects, "tweezers need at least one membrane energy term")

    resolved: dict[str, dict] = {}
    for section, values in raw.items():
        if section not in SCHEMA:
            raise _complain(section, "...", f"unknown section (known: {', '.join(SCHEMA)})")
        if not isinstance(values, dict):
            raise _complain(section, values, "must be a table")
        for key, value in values.items():
            if value is None:  # a resolved scene (results.json) stores unset overrides as null
                continue
            spec = SCHEMA[section].get(key)
            name = f"{section}.{key}"
            if spec is None:
                raise _complain(name, value, f"unknown key (known: {', '.join(SCHEMA[section])})")
            if not set(spec.effects) & set(effects):
                raise _complain(name, value, f"read only by effects {list(spec.effects)}, none listed")
            if isinstance(value, bool) != (spec.kind is bool) or not isinstance(value, spec.kind):
                raise _complain(name, value, f"must be of type {_type_name(spec.kind)}")
            if not _finite(value):  # TOML reads inf and nan as floats; no check below is meant for them
                raise _complain(name, value, "must be a finite number")
            if spec.check is not None and (why := spec.check(value)) is not None:
                raise _complain(name, value, why)
    for section, keys in SCHEMA.items():
        out = {}
        for key, spec in keys.items():
            if not set(spec.effects) & set(effects):
                continue
            value = raw.get(section, {}).get(key)
            if spec.when is not None:
                setting, values = spec.when
                chosen = _setting(raw, setting)
                if chosen not in values:
                    if value is not None:
                        raise _complain(f"{section}.{key}", value, f"read only with {setting} = "
                                        f"{' or '.join(map(repr, values))} (this scene's is {chosen!r})")
                    continue
            out[key] = spec.default if value is None else value
        if out:
            resolved[section] = out
    _check_relations(resolved)
    return resolved


def _setting(raw: dict, name: str):
    """A setting's value in a raw scene whose keys have passed their checks, or its default."""
    section, key = name.split(".")
    value = raw.get(section, {}).get(key)
    return SCHEMA[section][key].default if value is None else value


def _finite(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def _type_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join({int: "integer", float: "number", str: "string", list: "list"}[k] for k in kinds)


FEM_EDGE = 48
"""discretization.fem_elements_per_edge when unset (1,225 nodes, 3,528 unknowns): the tweezers' axial diameter at
200 pN within 0.6 % of the IGA shell's converged 17.081 um (docs/fem_shell.md)."""


def _check_method(s: dict) -> None:
    """The FEM resolution keys only under method = "fem"; the triangle shell in an electric scene only coupled (the
    field around a fixed membrane meshes the NURBS patch). Under the IGA field its nodes are fitted by a NURBS patch
    (coupling.fields.fitted)."""
    d, effects = s["discretization"], s["scene"]["effects"]
    fem_keys = ("fem_elements_per_edge", "fem_tip_grading")
    if d["method"] == "iga":
        for key in fem_keys:
            if d.get(key) is not None:
                raise _complain(f"discretization.{key}", d[key], 'read only by discretization.method = "fem"')
        return
    if "electric" in effects and not set(MECHANICS) & set(effects):
        raise _complain("discretization.method", d["method"], "the field around a fixed membrane has the IGA "
                        "shell's patch only (the triangle shell runs coupled, with mechanics effects)")
    for key, default in zip(fem_keys, (FEM_EDGE, 1.0)):
        if d[key] is None:
            d[key] = default


def _check_relations(s: dict) -> None:
    _check_method(s)
    contact = s["tweezers"]["contact"] if "tweezers" in s else None
    if contact in ("rigid", "hinged") and s["discretization"]["method"] != "iga":
        raise _complain("tweezers.contact", contact, "the glued bead is built on the IGA shell only "
                        "(discretization.method = 'iga')")
    if contact == "hinged" and s["discretization"]["grade_toward"] != "contact_knot":
        raise _complain("tweezers.contact", contact, "needs discretization.grade_toward = 'contact_knot' (its hinge "
                        "is the C0 knot line at the contact edge)")
    p, n = s["discretization"]["degree"], s["discretization"]["ctrl_per_dir"]
    if n < p + 1:
        raise _complain("discretization.ctrl_per_dir", n, f"too few control points for degree {p} (need >= {p + 1})")
    ratio, toward = s["discretization"]["grading_ratio"], s["discretization"]["grade_toward"]
    if toward in ("contact_edge", "contact_knot"):
        if "tweezers" not in s or s["geometry"]["shape"] != "rbc":
            raise _complain("discretization.grade_toward", toward, "needs the tweezers effect on the rbc shape")
        if isinstance(ratio, list) and toward == "contact_edge":
            raise _complain("discretization.grading_ratio", ratio, f"grade_toward = {toward!r} takes one ratio")
        if toward == "contact_knot" and s["tweezers"]["contact"] not in ("rigid", "hinged"):
            raise _complain("discretization.grade_toward", toward, "is the rigid contact's patch (tweezers.contact "
                            "= 'rigid' or 'hinged')")
    elif isinstance(ratio, list) and len(ratio) == 2 and ratio[1] != 1 and GRADE_TOWARD[toward][1] is None:
        raise _complain("discretization.grading_ratio", ratio, f"grade_toward = {toward!r} grades u only (v ratio 1)")
    held = s["discretization"]["grading_ctrl"]
    if held and held < p + 1:
        raise _complain("discretization.grading_ctrl", held, f"must be >= degree + 1 = {p + 1} (or 0)")
    if "material" in s:
        from coupling.materials import parameter_set  # raises SceneError naming the key

        parameter_set(s["material"])
    if s["output"]["measured_csv"]:
        from coupling.measured import read_measured_csv  # raises SceneError naming the key

        read_measured_csv(s["output"]["measured_csv"])
    if "electric" in s:
        e, m = s["electric"], s["field_mesh"]
        if e["membrane_C_F_per_m2"] == 0 and e["membrane_G_S_per_m2"] == 0:
            raise _complain("electric.membrane_C_F_per_m2", e["membrane_C_F_per_m2"],
                            "the membrane admittance G + i omega C is zero (give C or electric.membrane_G_S_per_m2)")
        if e["method"] == "fem" and m["membrane_size_um"] > m["max_size_um"]:
            raise _complain("field_mesh.membrane_size_um", m["membrane_size_um"],
                            f"must be at most field_mesh.max_size_um = {m['max_size_um']!r}")
        box = m["box_um"]
        if s["geometry"]["shape"] == "rbc" and box[2] <= s["geometry"]["radius_um"]:
            raise _complain("field_mesh.box_um", box, "the top electrode must lie beyond the cell (Lz > radius)")
        _check_membrane_voltage(s)


ELECTROPORATION_V = 1.0
"""Transmembrane voltage at which a cell membrane electroporates (about 1 V); the model's membrane is a fixed
admittance, without pores. Rule: the Schwan bound 1.5 E R on the membrane voltage of a sphere of the cell's radius
in the applied field E (electrodes: E = V / (2 Lz), the top electrode at V and the mid-plane at V/2, Lz away) above
1 V is a warning, above 10 V an error (the paper's 2 V scene: 0.59 V)."""
BREAKDOWN_FACTOR = 10.0


def membrane_voltage_bound(s: dict) -> tuple[str, float, float]:
    """(key, value, 1.5 E R in V) of an electric scene: the largest membrane voltage its load can induce."""
    e, R = s["electric"], s["geometry"]["radius_um"] * 1e-6
    if e["applied"] == "electrodes":
        key, value, field = "electric.voltage_V", e["voltage_V"], e["voltage_V"] / (2e-6 * s["field_mesh"]["box_um"][2])
    else:
        key, value, field = "electric.field_V_per_m", e["field_V_per_m"], e["field_V_per_m"]
    return key, value, 1.5 * field * R


def _check_membrane_voltage(s: dict) -> None:
    key, value, bound = membrane_voltage_bound(s)
    if bound > BREAKDOWN_FACTOR * ELECTROPORATION_V:
        raise _complain(key, value, f"induces up to {bound:.3g} V across the membrane (1.5 E R), over "
                                    f"{BREAKDOWN_FACTOR:g} times the ~{ELECTROPORATION_V:g} V at which a membrane "
                                    "electroporates; the model has no pores")


def scene_warnings(s: dict) -> list[str]:
    """Values inside the model's range but outside the physical one, each with its reason (coupling.run prints
    them)."""
    if "electric" not in s:
        return []
    key, value, bound = membrane_voltage_bound(s)
    if bound > ELECTROPORATION_V:
        return [f"{key} = {value!r} induces up to {bound:.3g} V across the membrane (1.5 E R), over the "
                f"~{ELECTROPORATION_V:g} V at which a real membrane electroporates; the model has no pores"]
    return []


SCENES = Path(__file__).resolve().parent.parent / "scenes"


def find_scene(path: str | Path) -> Path:
    """path itself when it exists; else, for a relative path, the project's own scene of that name: "scenes/x.toml",
    "x.toml" and "x" find scenes/x.toml from any working directory (the README's commands and API example)."""
    path = Path(path)
    if path.exists() or path.is_absolute():
        return path
    for candidate in (SCENES.parent / path, SCENES / path, SCENES / f"{path}.toml"):
        if candidate.is_file():
            return candidate
    return path


def load_scene(path: str | Path, overrides: list[str] = ()) -> dict:
    path = find_scene(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene = {str(path)!r}: no such file (nor a scene of that name in {SCENES})") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"scene = {str(path)!r}: not valid TOML ({err})") from None
    return resolve(raw, overrides)


def effects(scene: dict) -> set[str]:
    return set(scene["scene"]["effects"])


# ---- the typed scene (issue 23, item 2): each section of a resolved scene once as a frozen dataclass ----
# The classes are made from SCHEMA, so a key exists in one place; a key the scene does not read (another method's,
# IQN-ILS's reuse under Aitken) is None. Lists become tuples, so the objects are hashable and cannot change.
def _section_class(section: str) -> type:
    kinds = {key: (spec.kind if isinstance(spec.kind, type) else Any) for key, spec in SCHEMA[section].items()}
    name = "".join(part.capitalize() for part in section.split("_"))
    return make_dataclass(name, [(key, kinds[key] | None, None) for key in SCHEMA[section]], frozen=True)


SECTIONS = {section: _section_class(section) for section in SCHEMA if section != "scene"}


def _frozen(value):
    return tuple(_frozen(v) for v in value) if isinstance(value, list) else value


@dataclass(frozen=True)
class Scene:
    """A resolved scene, typed: `scene.electric.voltage_V`, `scene.field_iga.degree`; a section that the scene's
    effects do not read is None. `resolved` is the plain dict it was made from (what results.json records and what
    --resume compares)."""

    name: str
    effects: frozenset
    description: str
    geometry: Any
    discretization: Any
    material: Any
    tweezers: Any
    electric: Any
    field_mesh: Any
    field_iga: Any
    coupling: Any
    output: Any
    solver: Any
    resolved: dict = field(compare=False, repr=False)

    @classmethod
    def of(cls, resolved: dict) -> "Scene":
        """The typed view of resolve()'s output (load_scene's, api.load_scene's)."""
        head = resolved["scene"]
        sections = {s: SECTIONS[s](**{k: _frozen(v) for k, v in resolved[s].items()}) if s in resolved else None
                    for s in SECTIONS}
        return cls(head["name"], frozenset(head["effects"]), head["description"], **sections, resolved=resolved)


def typed(scene) -> Scene:
    """The typed scene of a resolved dict; a Scene is returned as it is. The builders and outputs take either:
    api.load_scene's dict is the scene a user edits, and coupling.scheme and coupling.fields still hand it along."""
    return scene if isinstance(scene, Scene) else Scene.of(scene)
