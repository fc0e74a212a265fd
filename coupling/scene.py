"""Scenes: one TOML format for every experiment; the listed effects decide which keys exist and what is built.

A scene names its effects (`membrane`, `area`, `bending`, `volume`, `tweezers`, `electric`). Each key below belongs to
one section and is read by the effects named beside it; a key that no listed effect reads, an unknown key or a value
out of range is a `SceneError` whose one-line message names the key and the value.
"""
from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

EFFECTS = ("membrane", "area", "bending", "volume", "tweezers", "electric")
MECHANICS = ("membrane", "area", "bending", "volume")
ANY = EFFECTS  # read whatever the scene lists


class SceneError(ValueError):
    """Bad scene input; the message is one line naming the key and value."""


@dataclass(frozen=True)
class Key:
    kind: type | tuple[type, ...]
    default: Any
    effects: tuple[str, ...] = ANY
    check: Callable[[Any], str | None] | None = None  # returns a complaint or None


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _at_least(n):
    return lambda v: None if v >= n else f"must be >= {n}"


def _one_of(*options):
    return lambda v: None if v in options else f"must be one of {', '.join(map(str, options))}"


# where a grading points: (toward) of u, v in shell_iga.nurbs.graded_breaks, None for a uniform direction
GRADE_TOWARD = {"z_tip": (1, 1), "rim": (1, None), "pole": (0, None)}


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
        "degree": Key(int, 3, check=_at_least(2)),
        "ctrl_per_dir": Key(int, 24, check=_at_least(3)),
        # knot spans in geometric progression: the span at the graded end `grading_ratio` times shorter than the
        # span at the other end (1: uniform); a number, or [u, v] for the two directions
        "grading_ratio": Key((int, float, list), 1.0, check=_grading_ratio),
        # z_tip: u toward the rim and v toward the plane y = 0, i.e. toward the point where the z axis (beads,
        # field) pierces the membrane; rim / pole: u only
        "grade_toward": Key(str, "z_tip", check=_one_of(*GRADE_TOWARD)),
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
    "field_mesh": {
        "box_um": Key(list, [25.0, 25.0, 10.0], _ELECTRIC, _box),
        "membrane_size_um": Key(_NUM, 0.5, _ELECTRIC, _positive),
        "growth": Key(_NUM, 0.3, _ELECTRIC, _positive),
        "max_size_um": Key(_NUM, 4.0, _ELECTRIC, _positive),
        "element": Key(str, "P2", _ELECTRIC, _one_of("P1", "P2")),
        "geometry_order": Key(int, 2, _ELECTRIC, _one_of(1, 2)),
        "solver": Key(str, "gamg", _ELECTRIC, _one_of("gamg", "mumps")),
        # remesh: gmsh for every surface; move: move the last gmsh mesh with the membrane while it stays good, i.e.
        # its worst cell keeps remesh_quality of its gmsh quality and no membrane edge stretches by remesh_stretch
        "motion": Key(str, "remesh", _ELECTRIC, _one_of("remesh", "move")),
        "remesh_quality": Key(_NUM, 0.5, _ELECTRIC, lambda v: None if 0 < v < 1 else "must lie in (0, 1)"),
        "remesh_stretch": Key(_NUM, 1.3, _ELECTRIC, lambda v: None if v > 1 else "must be > 1"),
    },
    # Resolution of the IGA field (electric.method = "iga"): degree and elements per direction of each patch family
    "field_iga": {
        "degree": Key(int, 3, _ELECTRIC, _at_least(2)),
        "elements_uv": Key(int, 8, _ELECTRIC, _at_least(1)),  # u and v, both patches
        "elements_interior": Key(int, 3, _ELECTRIC, _at_least(1)),  # w: cell centre -> membrane
        "elements_offset": Key(int, 2, _ELECTRIC, _at_least(1)),  # w: membrane -> its normal offset
        "elements_near": Key(int, 3, _ELECTRIC, _at_least(1)),  # w: offset -> intermediate surface
        "elements_far": Key(int, 3, _ELECTRIC, _at_least(1)),  # w: intermediate surface -> box
        "far_ratio": Key(_NUM, 3.0, _ELECTRIC, _positive),  # last / first element length toward the box
        "near_ratio": Key(_NUM, 1.0, _ELECTRIC, _positive),  # last / first element length, membrane -> intermediate
        "intermediate_radius_um": Key(_NUM, None, _ELECTRIC, _positive),  # unset: halfway membrane -> nearest face
        "offset_um": Key(_NUM, None, _ELECTRIC, _positive),  # unset: 0.15 of the membrane -> intermediate gap
    },
    "coupling": {
        "tolerance": Key(_NUM, 1e-3, _ELECTRIC, _positive),
        "max_iterations": Key(int, 12, _ELECTRIC, _at_least(1)),
        # coupling.acceleration (none: Algorithm 1 exactly as printed); reuse: converged voltage steps whose
        # quasi-Newton secants IQN-ILS keeps
        "acceleration": Key(str, "iqn-ils", _ELECTRIC, _one_of("iqn-ils", "aitken", "none")),
        "reuse": Key(int, 2, _ELECTRIC, _non_negative),
        # the shell solve carries the field's stiffness along the shell's softest mode (coupling.stabilisation)
        "stabilisation": Key(bool, True, _ELECTRIC),
        # probe the spring's stiffness only where |mu_1| < probe_below |l predicted| (coupling.stabilisation.
        # PROBE_BELOW); 0: at every step
        "probe_below": Key(_NUM, 0.0, _ELECTRIC, _non_negative),
    },
    "output": {
        # points per knot span and direction of the ParaView surfaces (0: none); see coupling.mechanics.SurfaceWriter
        "surface_samples_per_element": Key(int, 2, ANY, _non_negative),
        # measured diameters to overlay on diameters.png: CSV with columns load (pN or V), axial_um and optionally
        # transverse_um, axial_sd_um, transverse_sd_um; '#' lines are comments. "" for none.
        "measured_csv": Key(str, "", _MECH + _ELECTRIC),
    },
    "solver": {
        "tolerance": Key(_NUM, 1e-8, _MECH, _positive),
        "max_iterations": Key(int, 30, _MECH, _at_least(1)),
        "max_cuts": Key(int, 8, _MECH, _non_negative),
        # where Newton fails in the coupled run's shell solve: pseudo-transient continuation (the membrane relaxing
        # in the fluid) or the residual homotopy r(a) = (1 - t) r(a0)
        "fallback": Key(str, "pseudo-transient", _ELECTRIC, _one_of("pseudo-transient", "homotopy")),
    },
}


def _complain(key: str, value: Any, why: str) -> SceneError:
    return SceneError(f"{key} = {value!r}: {why}")


_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.+-]*")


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
            out[key] = spec.default if value is None else value
        if out:
            resolved[section] = out
    _check_relations(resolved)
    return resolved


def _finite(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def _type_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join({int: "integer", float: "number", str: "string", list: "list"}[k] for k in kinds)


def _check_relations(s: dict) -> None:
    p, n = s["discretization"]["degree"], s["discretization"]["ctrl_per_dir"]
    if n < p + 1:
        raise _complain("discretization.ctrl_per_dir", n, f"too few control points for degree {p} (need >= {p + 1})")
    ratio, toward = s["discretization"]["grading_ratio"], s["discretization"]["grade_toward"]
    if isinstance(ratio, list) and len(ratio) == 2 and ratio[1] != 1 and GRADE_TOWARD[toward][1] is None:
        raise _complain("discretization.grading_ratio", ratio, f"grade_toward = {toward!r} grades u only (v ratio 1)")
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
        if m["membrane_size_um"] > m["max_size_um"]:
            raise _complain("field_mesh.membrane_size_um", m["membrane_size_um"],
                            f"must be at most field_mesh.max_size_um = {m['max_size_um']!r}")
        box = m["box_um"]
        if s["geometry"]["shape"] == "rbc" and box[2] <= s["geometry"]["radius_um"]:
            raise _complain("field_mesh.box_um", box, "the top electrode must lie beyond the cell (Lz > radius)")


def load_scene(path: str | Path, overrides: list[str] = ()) -> dict:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SceneError(f"scene = {str(path)!r}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"scene = {str(path)!r}: not valid TOML ({err})") from None
    return resolve(raw, overrides)


def effects(scene: dict) -> set[str]:
    return set(scene["scene"]["effects"])
