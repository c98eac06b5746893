"""Seeded, deterministic simulator of a network of rotating surveillance radars.

Frames and units (see ``docs/contract.md``): WGS84 geodetic ``lat_deg``/``lon_deg``
and ellipsoidal heights in metres; radar polar = slant ``range_m`` from the
antenna and ``azimuth_deg`` clockwise from true north in the antenna's tangent
plane; times in seconds, plot time stamps UTC.  Internally "t" is true time in
seconds since ``ScenarioConfig.start_time``.

Measurement model per radar (signs as in the contract, bias = measured - true):

* the beam azimuth at true time t is ``360*(t - scan_phase_s)/scan_period_s mod 360``;
  a plot is made when the beam passes the aircraft's true azimuth, with
  probability ``detection_probability``, if the true slant range is at most
  ``max_range_m`` and the geometric elevation lies between the horizon and the
  cone of silence;
* ``azimuth_meas = azimuth_true + azimuth_bias_deg + noise`` (wrapped to [0, 360)),
  ``range_meas = range_true*(1 + range_gain) + range_bias_m + noise``, Gaussian
  noise; a fraction of outliers gets gross errors; a fraction of plots may be
  relabelled with another airborne aircraft's id (misassociation);
* the time stamp is ``true time + time_offset_s``; the position is where the
  aircraft truly was at the true time;
* ``altitude_m`` is the true ellipsoidal height quantised to 25 ft (Mode C/S),
  and ``lat_deg``/``lon_deg`` are computed from the *measured* polar and that
  altitude with :func:`pipeline.geodesy.polar_to_geodetic`, as a radar
  processor would.

Real-world effects (``ScenarioConfig``; off by default):

* ``pressure_altitude``: the plot carries ``pressure_altitude_ft``, what the
  aircraft's altimeter reports at its true height in the scenario's atmosphere
  (:class:`pipeline.estimate.heights.HeightModel`), quantised, and a NULL
  ``altitude_m``; lat/lon are placed with FL x 100 ft taken as height, as a
  processor without a height model does;
* refraction: ``range_true`` above is the straight chord plus the tropospheric
  excess (:mod:`pipeline.estimate.refraction`, ``refraction_n0``);
* transponder: each aircraft's reply-delay error adds its range offset
  c * (delay - 3 us) / 2 to every radar's range of it (before gain, bias, noise).

Plots are generated in chunks of true time (``chunk_s``), so a 24-hour run is
written in bounded memory by :func:`write_scenario`.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import geodesy
from pipeline.estimate.heights import HeightModel
from pipeline.estimate.refraction import Refraction
from pipeline.sim.config import (FT_M, SAC, ScenarioConfig, _STREAM_AIRCRAFT, _STREAM_PLOTS,
                                 _STREAM_TRAFFIC, _rng)
from pipeline.sim.radars import make_radars
from pipeline.sim.traffic import Traffic, _wrap180

PLOT_SCHEMA = pa.schema([
    ("radar_id", pa.string()), ("aircraft_id", pa.string()),
    ("time", pa.timestamp("us", tz="UTC")), ("range_m", pa.float64()),
    ("azimuth_deg", pa.float64()), ("altitude_m", pa.float64()),
    ("lat_deg", pa.float64()), ("lon_deg", pa.float64()),
])
# Extra columns with ``truth_columns=True`` (the contract lets readers ignore them).
TRUTH_SCHEMA = pa.schema([
    ("true_time", pa.timestamp("us", tz="UTC")), ("true_aircraft_id", pa.string()),
    ("true_lat_deg", pa.float64()), ("true_lon_deg", pa.float64()),
    ("true_height_m", pa.float64()), ("true_range_m", pa.float64()),
    ("true_azimuth_deg", pa.float64()), ("true_elevation_deg", pa.float64()),
    ("is_outlier", pa.bool_()), ("is_misassociated", pa.bool_()),
    ("true_range_excess_m", pa.float64()), ("true_transponder_offset_m", pa.float64()),
])
PRESSURE_FIELD = pa.field("pressure_altitude_ft", pa.float64())


class Scenario:
    """A simulated scenario: radars, sites, truth and (lazily) the plots table."""

    def __init__(self, config: ScenarioConfig):
        self.config = config
        self.radars = make_radars(config)
        self.traffic = Traffic(_rng(config.seed, _STREAM_TRAFFIC), duration_s=config.hours * 3600.0,
                               n_concurrent=config.n_aircraft_concurrent,
                               centre_lat_deg=config.centre_lat_deg,
                               centre_lon_deg=config.centre_lon_deg,
                               zone_radius_m=0.5 * config.zone_km * 1e3,
                               speed_change_fraction=config.speed_change_fraction,
                               climb_acceleration_mps2=config.climb_acceleration_mps2)
        self.height_model = HeightModel(**(config.atmosphere or {}), ref_lat_deg=config.centre_lat_deg,
                                        ref_lon_deg=config.centre_lon_deg, ref_time_s=0.0)
        self.refraction = Refraction(config.refraction_n0, config.refraction_scale_height_m)
        self.transponder_offset_m = self._transponder_offsets()
        self.counts: dict[str, int] | None = None
        self._plots: pa.Table | None = None
        self._chunk_rows: list[int] | None = None
        self._plots_path: Path | None = None

    def _transponder_offsets(self) -> np.ndarray:
        """Per flight: range offset (m) of its reply-delay error, clipped to the tolerance."""
        c = self.config
        draw = _rng(c.seed, _STREAM_AIRCRAFT).standard_normal(self.traffic.n_flights)
        lim = c.max_transponder_offset_m
        return np.clip(draw * c.transponder_delay_sigma_m, -lim, lim)

    @property
    def effects(self) -> dict:
        """True parameters of the real-world effects (for truth.json)."""
        c = self.config
        off = self.transponder_offset_m
        return {
            "pressure_altitude": c.pressure_altitude,
            "atmosphere": self.height_model.to_dict() | {"ref_time": "start_time"},
            "refraction": {"n0": c.refraction_n0, "scale_height_m": c.refraction_scale_height_m},
            "transponder": {"sigma_m": c.transponder_delay_sigma_m,
                            "max_offset_m": c.max_transponder_offset_m,
                            "range_offset_m": ({a: float(o) for a, o in
                                                zip(self.traffic.aircraft_ids.tolist(), off)}
                                               if c.transponder_delay_sigma_m > 0 else {})},
        }

    @property
    def plots(self) -> pa.Table:
        """All plots, sorted by time stamp (generated, or read back once written)."""
        if self._plots is None:
            if self._plots_path is not None:
                return pq.read_table(self._plots_path, memory_map=True)
            chunks = list(self.iter_plot_chunks())
            self._chunk_rows = [c.num_rows for c in chunks]
            self._plots = pa.concat_tables(chunks) if chunks else self._schema().empty_table()
        return self._plots

    @property
    def sites(self) -> pa.Table:
        """radar_id, lat_deg, lon_deg, height_m (antenna, ellipsoidal), name, sac, sic."""
        r = self.radars
        return pa.table({
            "radar_id": [x.radar_id for x in r], "lat_deg": [x.lat_deg for x in r],
            "lon_deg": [x.lon_deg for x in r], "height_m": [x.height_m for x in r],
            "name": [f"Simulated radar {x.radar_id}" for x in r],
            "sac": [SAC] * len(r), "sic": list(range(1, len(r) + 1))})

    @property
    def truth(self) -> dict:
        """Settings, counts (once the plots exist) and every radar's true parameters."""
        c = self.config
        return {
            "generator": "pipeline.sim.scenario", "format_version": 1, "seed": c.seed,
            "start_time": c.start_time.strftime("%Y-%m-%dT%H:%M:%S.%fZ").replace(".000000Z", "Z"),
            "hours": c.hours, "n_radars": c.n_radars,
            "n_aircraft_concurrent": c.n_aircraft_concurrent,
            "n_aircraft": int(self.traffic.n_flights), **(self.counts or {}),
            "outlier_fraction": 0.0 if c.noise_free else c.outlier_fraction,
            "misassociation_fraction": c.misassociation_fraction,
            "centre_lat_deg": c.centre_lat_deg, "centre_lon_deg": c.centre_lon_deg,
            "zone_km": c.zone_km, "min_separation_km": c.min_separation_km,
            "bias_free": c.bias_free, "noise_free": c.noise_free, "bias_overrides": c.biases,
            "altitude_quantum_m": c.altitude_quantum_m,
            "horizon_elevation_deg": c.horizon_elevation_deg,
            "cone_of_silence_deg": c.cone_of_silence_deg, "chunk_s": c.chunk_s,
            "speed_change_fraction": c.speed_change_fraction,
            "climb_acceleration_mps2": c.climb_acceleration_mps2,
            "conventions": {
                "azimuth": "azimuth_meas = azimuth_true + azimuth_bias_deg + noise, wrapped to [0, 360)",
                "range": "range_meas = range_true * (1 + range_gain) + range_bias_m + noise",
                "time": "time stamp = true time + time_offset_s; position at the true time",
                "scan": "beam azimuth at true time t (s since start_time) = "
                        "360 * (t - scan_phase_s) / scan_period_s mod 360",
                "altitude": "altitude_m = true ellipsoidal height rounded to altitude_quantum_m; with "
                            "pressure_altitude: pressure_altitude_ft = the atmosphere's pressure altitude "
                            "of the true height, rounded to altitude_quantum_m, and altitude_m NULL",
                "refraction": "range_true = chord + 1e-6 * integral of N0 exp(-z/H) along the chord",
                "transponder": "range_true += the aircraft's transponder range_offset_m (c*(delay-3us)/2)",
            },
            "effects": self.effects,
            "radars": [asdict(r) for r in self.radars],
        }

    def _schema(self) -> pa.Schema:
        base = list(PLOT_SCHEMA) + ([PRESSURE_FIELD] if self.config.pressure_altitude else [])
        return pa.schema(base + (list(TRUTH_SCHEMA) if self.config.truth_columns else []))

    def iter_plot_chunks(self) -> Iterator[pa.Table]:
        """Plots as tables in time order, one per chunk of true time (bounded memory).

        Clock offsets reorder plots across a chunk boundary, so plots stamped
        later than anything the next chunk can stamp earlier are held back.
        """
        counts = {"n_plots": 0, "n_outliers": 0, "n_misassociated": 0}
        min_offset_s = min(r.time_offset_s for r in self.radars)
        start_us = int(round(self.config.start_time.timestamp() * 1e6))
        held: dict | None = None
        for i, chunk in enumerate(self.traffic.chunks(self.config.chunk_s)):
            cols = _measure_chunk(self, chunk, _rng(self.config.seed, _STREAM_PLOTS, i), start_us)
            if held is not None:
                cols = {k: np.concatenate([held[k], cols[k]]) for k in cols}
            limit_us = start_us + int(round((chunk.t0_s + chunk.n_steps + min_offset_s) * 1e6))
            last = chunk.t0_s + chunk.n_steps >= self.config.hours * 3600.0
            order = np.lexsort((cols["flight"], cols["radar"], cols["time_us"]))
            n_out = len(order) if last else int(np.searchsorted(cols["time_us"][order], limit_us))
            held = {k: v[order[n_out:]] for k, v in cols.items()}
            out = {k: v[order[:n_out]] for k, v in cols.items()}
            counts["n_plots"] += n_out
            counts["n_outliers"] += int(out["outlier"].sum())
            counts["n_misassociated"] += int(out["misassociated"].sum())
            yield self._to_table(out)
        self.counts = counts

    def _to_table(self, c: dict) -> pa.Table:
        radar_ids = pa.array([r.radar_id for r in self.radars])
        aircraft_ids = pa.array(self.traffic.aircraft_ids.tolist())
        text = lambda idx, dic: pa.DictionaryArray.from_arrays(
            pa.array(idx, pa.int32()), dic).cast(pa.string())
        ts = pa.timestamp("us", tz="UTC")
        data = [text(c["radar"], radar_ids), text(c["label"], aircraft_ids),
                pa.array(c["time_us"], ts), c["range_m"], c["azimuth_deg"],
                c["altitude_m"], c["lat_deg"], c["lon_deg"]]
        if self.config.pressure_altitude:
            data[5] = pa.nulls(len(c["altitude_m"]), pa.float64())
            data.append(c["pressure_altitude_ft"])
        if self.config.truth_columns:
            data += [pa.array(c["true_us"], ts), text(c["flight"], aircraft_ids),
                     c["true_lat"], c["true_lon"], c["true_h"], c["true_range"],
                     c["true_az"], c["true_el"], c["outlier"], c["misassociated"],
                     c["excess"], c["transponder"]]
        return pa.Table.from_arrays(data, schema=self._schema())


# Metres of slack on the reach test: far more than the rounding of ECEF norms.
_REACH_SLACK_M = 1.0


def _flight_balls(x, y, z):
    """Per flight (column) a ball holding all its vertices of the chunk: (F, 3) centre, (F,) radius, ECEF m."""
    mid = x.shape[0] // 2
    centre = np.stack([x[mid], y[mid], z[mid]], axis=-1)
    reach = np.sqrt((x - x[mid]) ** 2 + (y - y[mid]) ** 2 + (z - z[mid]) ** 2).max(axis=0, initial=0.0)
    return centre, reach


def _measure_chunk(sc: Scenario, chunk, rng: np.random.Generator, start_us: int) -> dict:
    """Scan crossings, coverage, detection and measurement errors for one chunk."""
    cfg = sc.config
    x, y, z = geodesy.geodetic_to_ecef(chunk.lat_deg, chunk.lon_deg, chunk.h_m)
    valid = chunk.valid_interval()
    t_vertex = chunk.t0_s + np.arange(chunk.n_steps + 1, dtype=float)
    centre, reach = _flight_balls(x, y, z)
    parts = []
    for ri, r in enumerate(sc.radars):
        site = (r.lat_deg, r.lon_deg, r.height_m)
        # Only flights whose ball over the chunk comes within the radar's reach
        # (a network of many radars sees each flight from a few of them): the
        # others have no vertex near, so the plots are the same as over all.
        site_ecef = np.array(geodesy.geodetic_to_ecef(*site))
        cols = np.flatnonzero(np.sqrt(((centre - site_ecef) ** 2).sum(axis=1)) - reach
                              <= r.max_range_m + 500.0 + _REACH_SLACK_M)
        rng_m, az, el = geodesy.ecef_to_polar(*site, x[:, cols], y[:, cols], z[:, cols])
        # Loose prefilter (1 s of flight is < 300 m and < 1 deg of elevation).
        near = ((rng_m <= r.max_range_m + 500.0) & (el >= cfg.horizon_elevation_deg - 1.0)
                & (el <= cfg.cone_of_silence_deg + 1.0))
        kk, jc = np.nonzero(valid[:, cols] & (near[:-1] | near[1:]))
        jj = cols[jc]
        beam_rate = 360.0 / r.scan_period_s                      # deg/s
        # phase = beam - target azimuth, unwrapped across the piece; the beam
        # crosses the target where it passes a multiple of 360.
        ph0 = beam_rate * (t_vertex[kk] - r.scan_phase_s) - az[kk, jc]
        daz = _wrap180(az[kk + 1, jc] - az[kk, jc])
        ph1 = ph0 + beam_rate - daz
        m = np.floor(ph1 / 360.0)
        hit = m > np.floor(ph0 / 360.0)
        kk, jj, ph0, ph1, m, daz = kk[hit], jj[hit], ph0[hit], ph1[hit], m[hit], daz[hit]
        dt = (360.0 * m - ph0) / (ph1 - ph0)
        # Linear guess, then one Newton step on the exact position: the beam then
        # meets the true azimuth to ~1e-9 deg.
        lat, lon, h = chunk.position(kk, jj, dt)
        ta = geodesy.geodetic_to_polar(*site, lat, lon, h)[1]
        resid = _wrap180(beam_rate * (t_vertex[kk] + dt - r.scan_phase_s) - ta)
        dt = np.clip(dt - resid / (beam_rate - daz), 0.0, 1.0)
        lat, lon, h = chunk.position(kk, jj, dt)
        tr, ta, te = geodesy.geodetic_to_polar(*site, lat, lon, h)
        t_true = t_vertex[kk] + dt
        seen = ((tr <= r.max_range_m) & (te >= cfg.horizon_elevation_deg)
                & (te <= cfg.cone_of_silence_deg) & (t_true < cfg.hours * 3600.0))
        seen &= rng.random(seen.size) < r.detection_probability
        parts.append(dict(radar=np.full(seen.sum(), ri), k=kk[seen], j=jj[seen], t=t_true[seen],
                          true_lat=lat[seen], true_lon=lon[seen], true_h=h[seen],
                          true_range=tr[seen], true_az=ta[seen], true_el=te[seen]))
    p = {k: np.concatenate([q[k] for q in parts]) for k in parts[0]}
    n, ri = len(p["t"]), p["radar"]
    par = lambda name: np.array([getattr(r, name) for r in sc.radars])[ri]
    # Random numbers are drawn for every plot, so the streams do not depend on masks.
    noise_r = rng.standard_normal(n) * par("range_noise_m")
    noise_a = rng.standard_normal(n) * par("azimuth_noise_deg")
    outlier = rng.random(n) < (0.0 if cfg.noise_free else cfg.outlier_fraction)
    in_range = rng.random(n) < 0.5
    gross = rng.choice([-1.0, 1.0], n) * np.where(in_range, rng.uniform(1e3, 5e3, n),
                                                  rng.uniform(0.5, 2.0, n))
    noise_r += np.where(outlier & in_range, gross, 0.0)
    noise_a += np.where(outlier & ~in_range, gross, 0.0)
    flight = chunk.cols[p["j"]]
    excess, transponder = _propagation(sc, p, flight)
    range_m = ((p["true_range"] + excess + transponder) * (1.0 + par("range_gain"))
               + par("range_bias_m") + noise_r)
    az_m = np.mod(p["true_az"] + par("azimuth_bias_deg") + noise_a, 360.0)
    az_m = np.where(az_m >= 360.0, 0.0, az_m)
    alt_m, pressure_ft = _reported_altitude(sc, p)
    lat_m, lon_m, _ = geodesy.polar_to_geodetic(par("lat_deg"), par("lon_deg"), par("height_m"),
                                                range_m, az_m, alt_m)
    # Misassociation: the label of another aircraft airborne at that moment.
    mis = rng.random(n) < cfg.misassociation_fraction
    label = flight.copy()
    if mis.any():
        rows = chunk.alive[p["k"][mis]].copy()
        rows[np.arange(rows.shape[0]), p["j"][mis]] = False
        cum = np.cumsum(rows, axis=1)
        pick = np.floor(rng.random(rows.shape[0]) * cum[:, -1]).astype(int) + 1
        ok = cum[:, -1] > 0
        other = chunk.cols[np.argmax(cum >= pick[:, None], axis=1)]
        label[mis] = np.where(ok, other, flight[mis])
        mis[mis] = ok
    offset = par("time_offset_s")
    to_us = lambda t: start_us + np.rint(t * 1e6).astype(np.int64)
    return dict(radar=ri, flight=flight, label=label, time_us=to_us(p["t"] + offset),
                true_us=to_us(p["t"]), range_m=range_m, azimuth_deg=az_m, altitude_m=alt_m,
                lat_deg=lat_m, lon_deg=lon_m, true_lat=p["true_lat"], true_lon=p["true_lon"],
                true_h=p["true_h"], true_range=p["true_range"], true_az=p["true_az"],
                true_el=p["true_el"], outlier=outlier, misassociated=mis,
                pressure_altitude_ft=pressure_ft, excess=excess, transponder=transponder)


def _propagation(sc: Scenario, p: dict, flight: np.ndarray):
    """Per plot: tropospheric range excess (m) and the aircraft's transponder offset (m)."""
    if sc.config.refraction_n0 > 0:
        frames = geodesy.SiteFrames([r.lat_deg for r in sc.radars], [r.lon_deg for r in sc.radars],
                                    [r.height_m for r in sc.radars])
        excess = sc.refraction.slant_m(frames, p["radar"], p["true_range"], p["true_az"],
                                       p["true_h"]) - p["true_range"]
    else:
        excess = np.zeros(len(p["t"]))
    return excess, sc.transponder_offset_m[flight]


def _reported_altitude(sc: Scenario, p: dict):
    """(altitude_m used to place lat/lon, pressure_altitude_ft or NaN), both quantised.

    With pressure altitude, a processor without a height model places the plot
    with FL x 100 ft as height; that is what lat/lon then carry.
    """
    q = sc.config.altitude_quantum_m
    rnd = (lambda v: np.round(v / q) * q) if q > 0 else (lambda v: v.copy())
    if not sc.config.pressure_altitude:
        return rnd(p["true_h"]), np.full(len(p["t"]), np.nan)
    ft = sc.height_model.pressure_altitude_ft(p["true_h"], p["true_lat"], p["true_lon"], p["t"])
    if q > 0:                 # whole feet (25 ft for Mode S, 100 ft for Mode C)
        q_ft = round(q / FT_M, 6)
        ft = np.round(ft / q_ft) * q_ft
    return ft * FT_M, ft


def simulate_scenario(config: ScenarioConfig) -> Scenario:
    """Simulate in memory: ``.plots`` (pyarrow Table), ``.sites``, ``.truth``, ``.radars``."""
    scenario = Scenario(config)
    scenario.plots    # generate now: callers expect the table in memory
    return scenario

