"""Scenario settings of the simulator, and its seeded random streams.

Units: angles deg, distances m (``zone_km`` km), times s; ``start_time`` UTC.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

FT_M = 0.3048
ALTITUDE_QUANTUM_M = 25 * FT_M           # Mode C/S altitude resolution, 7.62 m
SAC = 25                                 # ASTERIX system area code given to all sites
MAX_CLOCK_OFFSET_S = 1.5
DEFAULT_START = datetime(2026, 1, 15, tzinfo=timezone.utc)
_STREAM_RADARS, _STREAM_TRAFFIC, _STREAM_PLOTS, _STREAM_AIRCRAFT = 0, 1, 2, 3
SPEED_OF_LIGHT_MS = 299_792_458.0
NOMINAL_REPLY_DELAY_US = 3.0             # SSR transponder reply delay that radars subtract
MAX_REPLY_DELAY_ERROR_US = 0.5           # ICAO Annex 10 tolerance: 3 +- 0.5 us (+-75 m of range)
# The realistic world's atmosphere (a warm, high-pressure day with weather
# gradients over the zone and a slow change over the hour; the geoid near 55N 37E
# is some 15 m above the ellipsoid): pipeline.estimate.heights.HeightModel fields.
REALISTIC_ATMOSPHERE = {
    "qnh_hpa": 1023.25, "isa_deviation_k": 10.0, "geoid_offset_m": 15.0,
    "qnh_gradient_east_hpa_per_100km": 0.8, "qnh_gradient_north_hpa_per_100km": -0.5,
    "qnh_rate_hpa_per_h": -0.6, "isa_deviation_gradient_east_k_per_100km": -0.4,
    "isa_deviation_gradient_north_k_per_100km": 0.6, "isa_deviation_rate_k_per_h": 0.5}
REALISTIC = {"pressure_altitude": True, "refraction_n0": 315.0, "transponder_delay_sigma_m": 25.0,
             "speed_change_fraction": 0.04, "climb_acceleration_mps2": 0.85}

@dataclass
class ScenarioConfig:
    """Scenario settings.

    ``biases``: explicit per-radar overrides, applied last: a list of dicts each
    with ``radar_index`` (0-based) or ``radar_id`` plus any RadarTruth fields,
    or a dict ``{index or id: {field: value}}``.  ``bias_free`` zeroes azimuth and
    range biases, gains and clock offsets; ``noise_free`` zeroes Gaussian noise
    and outliers.  ``altitude_quantum_m=0`` reports the unquantised height.
    ``truth_columns`` adds the true position etc. to every plot (extra columns).

    Real-world effects (all off by default, the paper's case; ``realistic``
    turns on every one not set explicitly):
    ``pressure_altitude``: plots carry ``pressure_altitude_ft`` (what an
    altimeter in ``atmosphere`` reports at the true height, quantised by
    ``altitude_quantum_m``) and a NULL ``altitude_m``; ``atmosphere``: the
    true :class:`pipeline.estimate.heights.HeightModel` fields (QNH, dT, their
    gradients and rates, geoid offset; reference point the zone centre,
    reference time the start); ``refraction_n0`` (N-units, 0 = straight rays)
    and ``refraction_scale_height_m``: measured range = chord + tropospheric
    excess; ``transponder_delay_sigma_m``: each aircraft's reply-delay error as
    a range offset c*d/2, Gaussian with this sigma, clipped to the +-0.5 us
    tolerance (+-75 m), the same for every radar.
    ``speed_change_fraction`` (e.g. 0.04): each aircraft's ground speed varies
    about its nominal speed by a seeded amplitude up to that fraction, with a
    period of 2-10 min (:mod:`pipeline.sim.traffic`); 0 keeps speeds constant.
    ``climb_acceleration_mps2`` (e.g. 0.85): in every climb (descent) the
    aircraft also speeds up (slows down) at a seeded constant along-track
    acceleration in [0.2, this] m/s^2 by 10-40 m/s; 0 (default) off.
    """

    seed: int = 1
    n_radars: int = 12
    hours: float = 1.0
    start_time: datetime = DEFAULT_START
    centre_lat_deg: float = 55.0
    centre_lon_deg: float = 37.0
    zone_km: float = 1000.0
    n_aircraft_concurrent: int = 200
    outlier_fraction: float = 0.002
    misassociation_fraction: float = 0.0
    biases: list[dict] | dict | None = None
    bias_free: bool = False
    noise_free: bool = False
    altitude_quantum_m: float = ALTITUDE_QUANTUM_M
    min_separation_km: float = 100.0
    horizon_elevation_deg: float = 0.0
    cone_of_silence_deg: float = 40.0
    truth_columns: bool = False
    speed_change_fraction: float | None = None   # >0: speeds vary by up to +- this fraction (off: 0; realistic: 0.04)
    climb_acceleration_mps2: float | None = None  # >0: speed ramps in climbs/descents (off: 0; realistic: 0.85)
    chunk_s: int = 600                   # true-time seconds per generated chunk (memory bound)
    realistic: bool = False
    pressure_altitude: bool | None = None
    atmosphere: dict | None = None
    refraction_n0: float | None = None
    refraction_scale_height_m: float = 7350.0
    transponder_delay_sigma_m: float | None = None

    def __post_init__(self):
        if isinstance(self.start_time, str):
            self.start_time = datetime.fromisoformat(self.start_time.replace("Z", "+00:00"))
        if self.start_time.tzinfo is None:
            self.start_time = self.start_time.replace(tzinfo=timezone.utc)
        self.start_time = self.start_time.astimezone(timezone.utc)
        for key, value in REALISTIC.items():
            if getattr(self, key) is None:
                setattr(self, key, value if self.realistic else type(value)(0))
        if self.atmosphere is None and self.realistic:
            self.atmosphere = dict(REALISTIC_ATMOSPHERE)
        if self.transponder_delay_sigma_m < 0 or self.refraction_n0 < 0 or self.climb_acceleration_mps2 < 0:
            raise ValueError("transponder_delay_sigma_m, refraction_n0 and climb_acceleration_mps2 must be >= 0")
        if self.n_radars < 1 or self.hours <= 0 or self.chunk_s < 1:
            raise ValueError("n_radars >= 1, hours > 0 and chunk_s >= 1 are required")


    @property
    def max_transponder_offset_m(self) -> float:
        return SPEED_OF_LIGHT_MS * MAX_REPLY_DELAY_ERROR_US * 1e-6 / 2.0


def atmosphere_of(realistic: bool, **uniform) -> dict | None:
    """Atmosphere fields: the realistic one (or standard) with the given uniform values set."""
    given = {k: float(v) for k, v in uniform.items() if v is not None}
    if not given:
        return None
    return {**(REALISTIC_ATMOSPHERE if realistic else {}), **given}


def _rng(seed: int, *key: int) -> np.random.Generator:
    # Independent, re-creatable streams: regenerating a chunk gives the same numbers.
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))

