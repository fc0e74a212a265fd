"""Scene `material` table -> shell_iga.constitutive.ParameterSet (Table 2 row plus single-entry overrides)."""
from __future__ import annotations

import dataclasses

from coupling.errors import SceneError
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


def parameter_set(material) -> ParameterSet:
    """The ParameterSet of a [material] section: the typed one (coupling.scene.Scene.material) or the TOML's dict."""
    if dataclasses.is_dataclass(material):
        material = dataclasses.asdict(material)
    base = PARAMETER_SETS[material["parameter_set"]]
    changes = {field: factor * float(material[key])
               for key, (field, factor) in _OVERRIDES.items() if material.get(key) is not None}
    L_0, L_max = changes.get("L_0", base.L_0), changes.get("L_max", base.L_max)
    if not L_0 < L_max:  # said here in the scene's nm: ParameterSet would say it in um
        key, other, value = ("L0_nm", "Lmax", L_max) if "L_0" in changes else ("Lmax_nm", "L0", L_0)
        raise SceneError(f"material.{key} = {material[key]!r}: L0 must be below Lmax "
                         f"({other} = {1e3 * value:.4g} nm in {material['parameter_set']})")
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as err:
        raise SceneError(f"material = {material['parameter_set']!r}: {err}") from None


def resolved_material(params: ParameterSet, reference_volume_um3: float) -> dict:
    """The values the shell uses, with units in the names: results.json shows these rather than the scene's
    unset (null) overrides."""
    return {"L_max_nm": 1e3 * params.L_max, "L0_nm": 1e3 * params.L_0, "persistence_nm": 1e3 * params.p,
            "q": params.q, "temperature_K": params.T, "kBT_pN_um": params.k_B_T, "kc_kBT": params.beta_k_c,
            "kc_pN_um": params.k_c, "kg_over_kc": params.k_g_over_k_c, "kg_pN_um": params.k_g,
            "ks_Atp_kBT": params.beta_A_tp_k_s, "ks_pN_per_um": params.k_s, "kv_V_kBT": params.beta_V_k_v,
            "kv_pN_per_um2": params.k_v(reference_volume_um3), "reference_volume_um3": reference_volume_um3,
            "links_per_triangle": params.links_per_triangle}
