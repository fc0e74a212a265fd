"""Scene `material` table -> shell_iga.constitutive.ParameterSet (Table 2 row plus single-entry overrides)."""
from __future__ import annotations

import dataclasses

from coupling.scene import SceneError
from shell_iga.constitutive import PARAMETER_SETS, ParameterSet

# scene key -> (ParameterSet field, factor from the scene's unit)
_OVERRIDES = {
    "Lmax_nm": ("L_max", 1e-3),
    "L0_nm": ("L_0", 1e-3),
    "persistence_nm": ("p", 1e-3),
    "temperature_K": ("T", 1.0),
    "kc_kBT": ("beta_k_c", 1.0),
    "kg_over_kc": ("k_g_over_k_c", 1.0),
    "ks_Atp_kBT": ("beta_A_tp_k_s", 1.0),
    "kv_V_kBT": ("beta_V_k_v", 1.0),
    "links_per_triangle": ("links_per_triangle", 1.0),
}


def parameter_set(material: dict) -> ParameterSet:
    base = PARAMETER_SETS[material["parameter_set"]]
    changes = {field: factor * float(material[key])
               for key, (field, factor) in _OVERRIDES.items() if material.get(key) is not None}
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as err:
        if base.L_0 < base.L_max and not changes.get("L_0", base.L_0) < changes.get("L_max", base.L_max):
            key = "material.L0_nm" if "L_0" in changes else "material.Lmax_nm"
            value = material[key.split(".")[1]]
            raise SceneError(f"{key} = {value!r}: L0 must be below Lmax ({err})") from None
        raise SceneError(f"material = {material['parameter_set']!r}: {err}") from None
