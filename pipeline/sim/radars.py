"""The simulated radars: true sites, biases, clock offsets, noise and scan timing.

Entry point: :func:`make_radars`.  Signs as in the contract: a bias is
measured minus true; ``time_offset_s`` is the radar's time stamp minus true time.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from pipeline.sim.config import MAX_CLOCK_OFFSET_S, ScenarioConfig, _STREAM_RADARS, _rng
from pipeline.sim.traffic import GEOD


@dataclass(kw_only=True)
class RadarTruth:
    """True parameters of one radar.  Angles deg, distances m, times s.

    ``time_offset_s`` = radar time stamp - true time; ``scan_phase_s`` = a true
    time (s since the scenario start) at which the beam points north.
    """

    radar_id: str
    lat_deg: float
    lon_deg: float
    height_m: float                       # antenna, above the WGS84 ellipsoid
    azimuth_bias_deg: float
    range_bias_m: float
    range_gain: float = 0.0               # dimensionless: range_true*(1+gain)
    time_offset_s: float
    range_noise_m: float                  # 1-sigma
    azimuth_noise_deg: float              # 1-sigma
    scan_period_s: float
    scan_phase_s: float
    detection_probability: float
    max_range_m: float                    # slant range


def _place_sites(rng, n, lat0, lon0, radius_m, min_sep_m):
    """Sites uniform over a disc (geodesic radius), at least ``min_sep_m`` apart."""
    lats, lons, tries = [], [], 0
    while len(lats) < n:
        lon, lat, _ = GEOD.fwd(lon0, lat0, rng.uniform(0, 360), radius_m * np.sqrt(rng.uniform()))
        if lats:
            dist = GEOD.inv(np.full(len(lats), lon), np.full(len(lats), lat), lons, lats)[2]
            tries += 1
            if np.min(dist) < min_sep_m:
                if tries % 2000 == 0:      # crowded: relax rather than loop forever
                    min_sep_m *= 0.9
                continue
        lats.append(lat)
        lons.append(lon)
    return np.array(lats), np.array(lons)


def make_radars(config: ScenarioConfig) -> list[RadarTruth]:
    """Draw the radars: sites, scan, noise, coverage, biases and clock offsets.

    Default biases follow the paper's test: about 5 of 12 radars with azimuth
    biases of 1-5 deg (one exactly +5.0), the rest within +-0.3 deg; about 4 of
    12 with range biases of 200-1000 m (one exactly +1000.0 m, a different
    radar), the rest within +-30 m.  Both special radars are chosen among those
    with at least two neighbours within 300 km, so they are well observed.
    """
    rng = _rng(config.seed, _STREAM_RADARS)
    n = config.n_radars
    lat, lon = _place_sites(rng, n, config.centre_lat_deg, config.centre_lon_deg,
                            0.4 * config.zone_km * 1e3, config.min_separation_km * 1e3)
    height = rng.uniform(50.0, 500.0, n)
    period = rng.uniform(4.0, 12.0, n)
    phase = rng.uniform(0.0, 1.0, n) * period
    pd = rng.uniform(0.85, 0.98, n)
    sig_r, sig_a = rng.uniform(30.0, 70.0, n), rng.uniform(0.05, 0.1, n)
    max_range = rng.uniform(250e3, 450e3, n)
    clock = rng.uniform(-MAX_CLOCK_OFFSET_S, MAX_CLOCK_OFFSET_S, n)
    # The two special radars (exactly 5 deg, exactly 1000 m) are distinct and
    # well overlapped; each heads its set of large biases.
    dist = np.array([GEOD.inv(np.full(n, lon[i]), np.full(n, lat[i]), lon, lat)[2]
                     for i in range(n)])
    well = np.nonzero((dist < 300e3).sum(axis=1) - 1 >= 2)[0]
    cands = rng.permutation(well if well.size >= 2 else np.arange(n))
    special_az, special_rg = cands[0], cands[-1]
    az_bias = rng.uniform(-0.3, 0.3, n)
    rg_bias = rng.uniform(-30.0, 30.0, n)
    for bias, special, count, lo, hi, exact in (
            (az_bias, special_az, round(n * 5 / 12), 1.0, 5.0, 5.0),
            (rg_bias, special_rg, round(n * 4 / 12), 200.0, 1000.0, 1000.0)):
        others = rng.permutation(np.delete(np.arange(n), special))[:max(0, count - 1)]
        bias[others] = rng.choice([-1.0, 1.0], others.size) * rng.uniform(lo, hi, others.size)
        bias[special] = exact
    radars = [RadarTruth(
        radar_id=f"R{i + 1:02d}", lat_deg=float(lat[i]), lon_deg=float(lon[i]),
        height_m=float(height[i]), azimuth_bias_deg=float(az_bias[i]),
        range_bias_m=float(rg_bias[i]), range_gain=0.0, time_offset_s=float(clock[i]),
        range_noise_m=float(sig_r[i]), azimuth_noise_deg=float(sig_a[i]),
        scan_period_s=float(period[i]), scan_phase_s=float(phase[i]),
        detection_probability=float(pd[i]), max_range_m=float(max_range[i]))
        for i in range(n)]
    for r in radars:
        if config.bias_free:
            r.azimuth_bias_deg = r.range_bias_m = r.range_gain = r.time_offset_s = 0.0
        if config.noise_free:
            r.range_noise_m = r.azimuth_noise_deg = 0.0
    _apply_overrides(radars, config.biases)
    return radars


def _apply_overrides(radars: list[RadarTruth], overrides) -> None:
    if not overrides:
        return
    items = ([{"radar_index": k, **v} for k, v in overrides.items()]
             if isinstance(overrides, dict) else [dict(o) for o in overrides])
    names = {f.name for f in fields(RadarTruth)} - {"radar_id"}
    ids = [r.radar_id for r in radars]
    for item in items:
        key = item.pop("radar_index", None)
        key = item.pop("radar_id", key)
        idx = ids.index(key) if isinstance(key, str) else key
        if not isinstance(idx, int) or not 0 <= idx < len(radars):
            raise ValueError(f"bias override names no radar: {key!r}")
        bad = set(item) - names
        if bad:
            raise ValueError(f"unknown RadarTruth fields in override: {sorted(bad)}")
        for name, value in item.items():
            setattr(radars[idx], name, float(value))

