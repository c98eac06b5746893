"""Simulated ADS-B reports: ``adsb.parquet`` beside a scenario's plots.

A seeded share ``fraction`` of the flights is ADS-B equipped.  Each equipped
flight reports once a second, at a fixed sub-second phase of its own, while
airborne, in the ``adsb_reports`` columns:

* ``time``: true (GNSS) time, UTC, to the microsecond: no clock offset;
* ``lat_deg``, ``lon_deg``: the true position plus horizontal noise whose
  size follows the flight's NACp.  NACp bounds the 95 % horizontal error
  (EPU: 11 < 3 m, 10 < 10 m, 9 < 30 m, 8 < 92.6 m, 7 < 185.2 m; DO-260B
  table 2-14); the simulated error is Gaussian with that bound as its 95 %
  radius (per-axis sigma = EPU / 2.448), i.e. as bad as the category allows;
* ``geometric_altitude_m``: the true ellipsoidal height plus Gaussian noise
  of :data:`VERTICAL_SIGMA_M` (a GNSS vertical error of that size);
* ``pressure_altitude_ft``: what the aircraft's altimeter reports at its true
  position through the scenario's atmosphere (``scenario.height_model``, the
  :class:`pipeline.estimate.heights.HeightModel` the plots' Mode C comes
  from), quantised to the 25 ft (1/4 FL) of I021/145.  On a non-standard day
  it differs from the true height in feet (on the realistic world's warm,
  high-pressure day by -320 ft at sea level, -1,300 ft at 9 km).  In a
  scenario without ``pressure_altitude`` the plots' altimeters report the
  true height, and so does ADS-B (in feet, quantised to 25 ft);
* ``nacp`` per flight (drawn from :data:`NACP_SHARES`), ``nic`` = 8,
  ``nucp`` NULL (DO-260B transponders).

With the scenario's ``truth_columns``, the true position is added
(``true_lat_deg``, ``true_lon_deg``, ``true_height_m``; extra columns that
readers ignore).  The random streams (equipage, NACp, phase, noise) are their own
(:data:`STREAM_ADSB`): adding ADS-B does not change the plots.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import geodesy
from pipeline.sim.config import FT_M, _rng

__all__ = ["ADSB_FILE_SCHEMA", "EPU_M", "NACP_SHARES", "PRESSURE_QUANTUM_FT", "adsb_reports", "write_adsb"]

STREAM_ADSB = 7                     # random stream key (the scenario uses 0, 1, 2)
EPU_M = {11: 3.0, 10: 10.0, 9: 30.0, 8: 92.6, 7: 185.2}     # 95 % horizontal bound per NACp
NACP_SHARES = {11: 0.2, 10: 0.4, 9: 0.25, 8: 0.1, 7: 0.05}  # share of equipped flights
VERTICAL_SIGMA_M = 10.0
PRESSURE_QUANTUM_FT = 25.0          # I021/145 flight level LSB, 1/4 FL
_R95 = np.sqrt(-2.0 * np.log(0.05))  # 95 % radius of a 2-D Gaussian in per-axis sigmas (2.448)

ADSB_FILE_SCHEMA = pa.schema([
    ("aircraft_id", pa.string()), ("time", pa.timestamp("us", tz="UTC")),
    ("lat_deg", pa.float64()), ("lon_deg", pa.float64()),
    ("geometric_altitude_m", pa.float64()), ("pressure_altitude_ft", pa.float64()),
    ("nacp", pa.int16()), ("nic", pa.int16()), ("nucp", pa.int16()),
])


def _equipage(scenario, fraction: float):
    """(equipped flags, NACp, report phase in s) per flight of the scenario's traffic."""
    n = scenario.traffic.n_flights
    rng = _rng(scenario.config.seed, STREAM_ADSB)
    equipped = rng.random(n) < fraction
    levels = np.array(list(NACP_SHARES))
    nacp = rng.choice(levels, n, p=np.array(list(NACP_SHARES.values())))
    phase = rng.random(n)
    return equipped, nacp, phase


def _chunk_reports(scenario, chunk, i: int, equipped, nacp, phase, start_us: int) -> dict:
    """The ADS-B reports of one traffic chunk: pieces k..k+1 of equipped, airborne flights."""
    valid = chunk.valid_interval() & equipped[chunk.cols][None, :]
    kk, jj = np.nonzero(valid)
    flight = chunk.cols[jj]
    dt_s = phase[flight]
    t_s = chunk.t0_s + kk + dt_s
    keep = t_s < scenario.config.hours * 3600.0
    kk, jj, flight, dt_s, t_s = kk[keep], jj[keep], flight[keep], dt_s[keep], t_s[keep]
    lat, lon, h = chunk.position(kk, jj, dt_s)
    rng = _rng(scenario.config.seed, STREAM_ADSB, i + 1)
    epu_by_nacp = np.zeros(12)
    epu_by_nacp[list(EPU_M)] = list(EPU_M.values())
    sigma_h = epu_by_nacp[nacp[flight]] / _R95
    east, north = rng.standard_normal(len(t_s)) * sigma_h, rng.standard_normal(len(t_s)) * sigma_h
    up = rng.standard_normal(len(t_s)) * VERTICAL_SIGMA_M
    x, y, z = geodesy.enu_to_ecef(east, north, up, lat, lon, h)
    lat_m, lon_m, h_m = geodesy.ecef_to_geodetic(x, y, z)
    # the altimeter senses the true position, not the GNSS solution; t_s is s since the
    # scenario start, the height model's time frame (ref_time_s = 0)
    if scenario.config.pressure_altitude:
        pressure_ft = scenario.height_model.pressure_altitude_ft(h, lat, lon, t_s)
    else:
        pressure_ft = np.asarray(h) / FT_M
    pressure_ft = np.round(pressure_ft / PRESSURE_QUANTUM_FT) * PRESSURE_QUANTUM_FT
    return dict(flight=flight, time_us=start_us + np.rint(t_s * 1e6).astype(np.int64),
                lat=np.asarray(lat_m), lon=np.asarray(lon_m), h=np.asarray(h_m), p=pressure_ft,
                nacp=nacp[flight], true_lat=np.asarray(lat), true_lon=np.asarray(lon), true_h=np.asarray(h))


def adsb_reports(scenario, fraction: float) -> pa.Table:
    """The ADS-B reports of ``fraction`` (0..1) of the scenario's flights, in time order."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"ADS-B fraction must be in [0, 1], got {fraction}")
    cfg = scenario.config
    equipped, nacp, phase = _equipage(scenario, fraction)
    start_us = int(round(cfg.start_time.timestamp() * 1e6))
    parts = [_chunk_reports(scenario, chunk, i, equipped, nacp, phase, start_us)
             for i, chunk in enumerate(scenario.traffic.chunks(cfg.chunk_s))]
    c = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    order = np.lexsort((c["flight"], c["time_us"]))
    n = len(order)
    table = pa.Table.from_arrays([
        pa.array(scenario.traffic.aircraft_ids[c["flight"][order]]),
        pa.array(c["time_us"][order], pa.int64()).cast(pa.timestamp("us", tz="UTC")),
        pa.array(c["lat"][order]), pa.array(c["lon"][order]), pa.array(c["h"][order]), pa.array(c["p"][order]),
        pa.array(c["nacp"][order].astype(np.int16)), pa.array(np.full(n, 8, np.int16)),
        pa.nulls(n, pa.int16()),
    ], schema=ADSB_FILE_SCHEMA)
    if cfg.truth_columns:
        for name, key in (("true_lat_deg", "true_lat"), ("true_lon_deg", "true_lon"), ("true_height_m", "true_h")):
            table = table.append_column(name, pa.array(c[key][order]))
    return table


def write_adsb(scenario, fraction: float, path: Path) -> Path:
    """Write :func:`adsb_reports` to ``path`` (Parquet); returns the path."""
    pq.write_table(adsb_reports(scenario, fraction), path)
    return path
