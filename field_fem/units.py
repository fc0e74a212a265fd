"""SI electrical data of a scene -> the field solver's units (um, V, pN): the only place where factors of 10 live.

With lengths in um, conductivities are S/um and admittances S/um^2, so E = -grad Phi is in V/um, and
eps0 = 8.854e-12 N/V^2 = 8.854 pN/V^2 makes eps E^2 come out in pN/um^2 = Pa.
"""
import numpy as np

VACUUM_PERMITTIVITY = 8.8541878128e-12  # F/m = N/V^2
PER_METRE = 1e-6  # 1/m -> 1/um
PER_SQUARE_METRE = 1e-12  # 1/m^2 -> 1/um^2
PICONEWTON_PER_NEWTON = 1e12


def angular_frequency(frequency):
    """omega = 2 pi f (rad/s) from f in Hz."""
    if not np.isfinite(frequency) or frequency < 0:
        raise ValueError(f"frequency must be finite and >= 0 Hz, got {frequency}")
    return 2.0 * np.pi * frequency


def complex_conductivity(sigma, eps_r, frequency):
    """sigma* = sigma_k + i omega eps_k eps0 (eq. 35, with the omega the printed equation drops), in S/um."""
    if sigma < 0 or eps_r < 0:
        raise ValueError(f"conductivity and relative permittivity must be >= 0, got sigma={sigma}, eps_r={eps_r}")
    return (sigma + 1j * angular_frequency(frequency) * eps_r * VACUUM_PERMITTIVITY) * PER_METRE


def admittance(conductance, capacitance, frequency):
    """Y = G + i omega C per unit area (eqs. 36, 38), from S/m^2 and F/m^2 to S/um^2."""
    if conductance < 0 or capacitance < 0:
        raise ValueError(f"conductance and capacitance must be >= 0, got G={conductance}, C={capacitance}")
    return (conductance + 1j * angular_frequency(frequency) * capacitance) * PER_SQUARE_METRE


def permittivity(eps_r):
    """eps = eps0 eps_k in pN/V^2, so that eps |E|^2 with E in V/um is a stress in Pa."""
    return eps_r * VACUUM_PERMITTIVITY * PICONEWTON_PER_NEWTON


def field_strength(volts_per_metre):
    """An electric field in V/m -> V/um."""
    return volts_per_metre * PER_METRE
