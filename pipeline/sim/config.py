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
_STREAM_RADARS, _STREAM_TRAFFIC, _STREAM_PLOTS = 0, 1, 2

@dataclass
class ScenarioConfig:
    """Scenario settings.

    ``biases``: explicit per-radar overrides, applied last: a list of dicts each
    with ``radar_index`` (0-based) or ``radar_id`` plus any RadarTruth fields,
    or a dict ``{index or id: {field: value}}``.  ``bias_free`` zeroes azimuth and
    range biases, gains and clock offsets; ``noise_free`` zeroes Gaussian noise
    and outliers.  ``altitude_quantum_m=0`` reports the unquantised height.
    ``truth_columns`` adds the true position etc. to every plot (extra columns).
    ``speed_change_fraction`` (e.g. 0.04): each aircraft's ground speed varies
    about its nominal speed by a seeded amplitude up to that fraction, with a
    period of 2-10 min (:mod:`pipeline.sim.traffic`); 0 keeps speeds constant.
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
    speed_change_fraction: float = 0.0   # >0: ground speeds vary by up to +- this fraction over minutes (off: 0)
    chunk_s: int = 600                   # true-time seconds per generated chunk (memory bound)

    def __post_init__(self):
        if isinstance(self.start_time, str):
            self.start_time = datetime.fromisoformat(self.start_time.replace("Z", "+00:00"))
        if self.start_time.tzinfo is None:
            self.start_time = self.start_time.replace(tzinfo=timezone.utc)
        self.start_time = self.start_time.astimezone(timezone.utc)
        if self.n_radars < 1 or self.hours <= 0 or self.chunk_s < 1:
            raise ValueError("n_radars >= 1, hours > 0 and chunk_s >= 1 are required")


def _rng(seed: int, *key: int) -> np.random.Generator:
    # Independent, re-creatable streams: regenerating a chunk gives the same numbers.
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))

