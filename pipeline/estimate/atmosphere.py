"""Pressure altitude, pressure and height: the ISA and a non-standard real atmosphere.

Units: pressure altitude ``pressure_altitude_ft`` (feet; Mode C/S, CAT048 I048/090
is FL x 100 ft), pressures hPa, temperatures K, heights m.

Source: ICAO Doc 7488/3, *Manual of the ICAO Standard Atmosphere* (1993): the ISA
troposphere has sea-level pressure 1013.25 hPa and temperature T0 = 288.15 K and a
lapse rate L = 0.0065 K/m up to the tropopause at 11 000 m geopotential, where it is
isothermal at 216.65 K (to 20 km).  In the troposphere

    p = 1013.25 hPa * (1 - L H_p / T0) ** (g0 / (R L)),   g0 / (R L) = 5.2559,

with H_p the pressure altitude in geopotential metres; above 11 km
``p = p11 * exp(-g0 (H_p - 11000) / (R * 216.65))``, p11 = 226.32 hPa.

The real atmosphere of a run has sea-level pressure ``qnh_hpa`` and a temperature
offset ``isa_deviation_k`` = dT from the ISA at every level (the usual altimetry
model: T(z) = T_ISA(z) + dT).  A pressure level p then lies at the geopotential
height (hydrostatic equation integrated with that profile)

    z = (T0 + dT) / L * (1 - (p / QNH) ** (R L / g0))            below its tropopause,
    z = z_t + R (216.65 + dT) / g0 * ln(p_t / p)                  above it,

with the tropopause at z_t = 11 000 m (temperature 216.65 + dT) and p_t the pressure
there.  Geopotential height is turned into geometric (orthometric) height with the
ISA's Earth radius r0 = 6 356 766 m: h = r0 H / (r0 - H) (19 m at 11 km: it is real
height, not a convention).  The ellipsoidal height adds the geoid undulation N.
Not modelled: latitude variation of g (< 0.3 %), humidity (virtual temperature,
a few metres), an inversion or a lapse rate other than L.
"""
from __future__ import annotations

import numpy as np

FT_M = 0.3048                     # international foot, exact
P0_HPA = 1013.25                  # ISA sea-level pressure
T0_K = 288.15                     # ISA sea-level temperature
LAPSE_K_PER_M = 0.0065            # ISA tropospheric lapse rate
G0_MS2 = 9.80665                  # standard gravity
R_AIR = 287.05287                 # specific gas constant of dry air, J/(kg K) (ICAO)
EXPONENT = G0_MS2 / (R_AIR * LAPSE_K_PER_M)   # 5.25588, the g/(R L) of the ISA
TROPOPAUSE_M = 11000.0            # geopotential
T_TROPOPAUSE_K = T0_K - LAPSE_K_PER_M * TROPOPAUSE_M            # 216.65 K
P_TROPOPAUSE_HPA = P0_HPA * (T_TROPOPAUSE_K / T0_K) ** EXPONENT   # 226.32 hPa
EARTH_RADIUS_ISA_M = 6356766.0    # radius used by the ISA for geopotential <-> geometric


def isa_pressure_hpa(pressure_altitude_ft):
    """ISA pressure (hPa) of a pressure altitude (ft); troposphere and lower stratosphere."""
    h = np.asarray(pressure_altitude_ft, dtype=float) * FT_M
    low = P0_HPA * np.power(np.maximum(1.0 - LAPSE_K_PER_M * h / T0_K, 1e-12), EXPONENT)
    high = P_TROPOPAUSE_HPA * np.exp(-G0_MS2 * (h - TROPOPAUSE_M) / (R_AIR * T_TROPOPAUSE_K))
    return np.where(h <= TROPOPAUSE_M, low, high)


def isa_pressure_altitude_ft(pressure_hpa):
    """Inverse of :func:`isa_pressure_hpa`: pressure (hPa) -> pressure altitude (ft)."""
    p = np.asarray(pressure_hpa, dtype=float)
    low = T0_K / LAPSE_K_PER_M * (1.0 - np.power(p / P0_HPA, 1.0 / EXPONENT))
    high = TROPOPAUSE_M + R_AIR * T_TROPOPAUSE_K / G0_MS2 * np.log(P_TROPOPAUSE_HPA / p)
    return np.where(p >= P_TROPOPAUSE_HPA, low, high) / FT_M


def geopotential_height_m(pressure_hpa, qnh_hpa=P0_HPA, isa_deviation_k=0.0):
    """Geopotential height (m) of a pressure level in the atmosphere (QNH hPa, dT K)."""
    p = np.asarray(pressure_hpa, dtype=float)
    t_sea = T0_K + np.asarray(isa_deviation_k, dtype=float)
    qnh = np.asarray(qnh_hpa, dtype=float)
    low = t_sea / LAPSE_K_PER_M * (1.0 - np.power(p / qnh, 1.0 / EXPONENT))
    p_t = qnh * np.power(1.0 - LAPSE_K_PER_M * TROPOPAUSE_M / t_sea, EXPONENT)
    high = TROPOPAUSE_M + R_AIR * (t_sea - LAPSE_K_PER_M * TROPOPAUSE_M) / G0_MS2 * np.log(p_t / p)
    return np.where(p >= p_t, low, high)


def geopotential_to_geometric_m(geopotential_m):
    """Geometric height (m) of a geopotential height (m): h = r0 H / (r0 - H), ISA r0."""
    g = np.asarray(geopotential_m, dtype=float)
    return EARTH_RADIUS_ISA_M * g / (EARTH_RADIUS_ISA_M - g)


def geometric_to_geopotential_m(geometric_m):
    """Inverse of :func:`geopotential_to_geometric_m`: H = r0 h / (r0 + h)."""
    h = np.asarray(geometric_m, dtype=float)
    return EARTH_RADIUS_ISA_M * h / (EARTH_RADIUS_ISA_M + h)


def pressure_hpa_at(orthometric_m, qnh_hpa=P0_HPA, isa_deviation_k=0.0):
    """Pressure (hPa) at an orthometric (geometric) height: inverse of the height of a level."""
    z = geometric_to_geopotential_m(orthometric_m)
    t_sea = T0_K + np.asarray(isa_deviation_k, dtype=float)
    qnh = np.asarray(qnh_hpa, dtype=float)
    low = qnh * np.power(np.maximum(1.0 - LAPSE_K_PER_M * z / t_sea, 1e-12), EXPONENT)
    p_t = qnh * np.power(1.0 - LAPSE_K_PER_M * TROPOPAUSE_M / t_sea, EXPONENT)
    high = p_t * np.exp(-G0_MS2 * (z - TROPOPAUSE_M) / (R_AIR * (t_sea - LAPSE_K_PER_M * TROPOPAUSE_M)))
    return np.where(z <= TROPOPAUSE_M, low, high)


def pressure_altitude_to_height_m(pressure_altitude_ft, qnh_hpa=P0_HPA, isa_deviation_k=0.0,
                                  geoid_offset_m=0.0):
    """Ellipsoidal height (m, WGS84) of an aircraft reporting ``pressure_altitude_ft``.

    Pressure level from the ISA, its orthometric height in the real atmosphere
    (QNH hPa, dT K, each a scalar or one value per plot), plus the geoid
    undulation ``geoid_offset_m`` (ellipsoid to geoid, m).
    """
    p = isa_pressure_hpa(pressure_altitude_ft)
    z = geopotential_to_geometric_m(geopotential_height_m(p, qnh_hpa, isa_deviation_k))
    return z + np.asarray(geoid_offset_m, dtype=float)


def height_to_pressure_altitude_ft(height_m, qnh_hpa=P0_HPA, isa_deviation_k=0.0, geoid_offset_m=0.0):
    """Pressure altitude (ft) an altimeter reports at ellipsoidal height ``height_m``."""
    p = pressure_hpa_at(np.asarray(height_m, dtype=float) - geoid_offset_m, qnh_hpa, isa_deviation_k)
    return isa_pressure_altitude_ft(p)
