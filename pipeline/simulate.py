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

Plots are generated in chunks of true time (``chunk_s``), so a 24-hour run is
written in bounded memory by :func:`write_scenario`.
"""
from __future__ import annotations

import csv
import json
import os
from dataclasses import asdict, dataclass, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import geodesy
from pipeline.traffic import GEOD, Traffic, _wrap180

FT_M = 0.3048
ALTITUDE_QUANTUM_M = 25 * FT_M           # Mode C/S altitude resolution, 7.62 m
SAC = 25                                 # ASTERIX system area code given to all sites
MAX_CLOCK_OFFSET_S = 1.5
DEFAULT_START = datetime(2026, 1, 15, tzinfo=timezone.utc)
_STREAM_RADARS, _STREAM_TRAFFIC, _STREAM_PLOTS = 0, 1, 2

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
])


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


@dataclass
class ScenarioConfig:
    """Scenario settings.

    ``biases``: explicit per-radar overrides, applied last: a list of dicts each
    with ``radar_index`` (0-based) or ``radar_id`` plus any RadarTruth fields,
    or a dict ``{index or id: {field: value}}``.  ``bias_free`` zeroes azimuth and
    range biases, gains and clock offsets; ``noise_free`` zeroes Gaussian noise
    and outliers.  ``altitude_quantum_m=0`` reports the unquantised height.
    ``truth_columns`` adds the true position etc. to every plot (extra columns).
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


class Scenario:
    """A simulated scenario: radars, sites, truth and (lazily) the plots table."""

    def __init__(self, config: ScenarioConfig):
        self.config = config
        self.radars = make_radars(config)
        self.traffic = Traffic(_rng(config.seed, _STREAM_TRAFFIC), duration_s=config.hours * 3600.0,
                               n_concurrent=config.n_aircraft_concurrent,
                               centre_lat_deg=config.centre_lat_deg,
                               centre_lon_deg=config.centre_lon_deg,
                               zone_radius_m=0.5 * config.zone_km * 1e3)
        self.counts: dict[str, int] | None = None
        self._plots: pa.Table | None = None
        self._chunk_rows: list[int] | None = None
        self._plots_path: Path | None = None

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
            "generator": "pipeline.simulate", "format_version": 1, "seed": c.seed,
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
            "conventions": {
                "azimuth": "azimuth_meas = azimuth_true + azimuth_bias_deg + noise, wrapped to [0, 360)",
                "range": "range_meas = range_true * (1 + range_gain) + range_bias_m + noise",
                "time": "time stamp = true time + time_offset_s; position at the true time",
                "scan": "beam azimuth at true time t (s since start_time) = "
                        "360 * (t - scan_phase_s) / scan_period_s mod 360",
                "altitude": "altitude_m = true ellipsoidal height rounded to altitude_quantum_m",
            },
            "radars": [asdict(r) for r in self.radars],
        }

    def _schema(self) -> pa.Schema:
        if self.config.truth_columns:
            return pa.schema(list(PLOT_SCHEMA) + list(TRUTH_SCHEMA))
        return PLOT_SCHEMA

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
        if self.config.truth_columns:
            data += [pa.array(c["true_us"], ts), text(c["flight"], aircraft_ids),
                     c["true_lat"], c["true_lon"], c["true_h"], c["true_range"],
                     c["true_az"], c["true_el"], c["outlier"], c["misassociated"]]
        return pa.Table.from_arrays(data, schema=self._schema())


def _measure_chunk(sc: Scenario, chunk, rng: np.random.Generator, start_us: int) -> dict:
    """Scan crossings, coverage, detection and measurement errors for one chunk."""
    cfg = sc.config
    x, y, z = geodesy.geodetic_to_ecef(chunk.lat_deg, chunk.lon_deg, chunk.h_m)
    valid = chunk.valid_interval()
    t_vertex = chunk.t0_s + np.arange(chunk.n_steps + 1, dtype=float)
    parts = []
    for ri, r in enumerate(sc.radars):
        site = (r.lat_deg, r.lon_deg, r.height_m)
        rng_m, az, el = geodesy.ecef_to_polar(*site, x, y, z)
        # Loose prefilter (1 s of flight is < 300 m and < 1 deg of elevation).
        near = ((rng_m <= r.max_range_m + 500.0) & (el >= cfg.horizon_elevation_deg - 1.0)
                & (el <= cfg.cone_of_silence_deg + 1.0))
        kk, jj = np.nonzero(valid & (near[:-1] | near[1:]))
        beam_rate = 360.0 / r.scan_period_s                      # deg/s
        # phase = beam - target azimuth, unwrapped across the piece; the beam
        # crosses the target where it passes a multiple of 360.
        ph0 = beam_rate * (t_vertex[kk] - r.scan_phase_s) - az[kk, jj]
        daz = _wrap180(az[kk + 1, jj] - az[kk, jj])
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
    range_m = p["true_range"] * (1.0 + par("range_gain")) + par("range_bias_m") + noise_r
    az_m = np.mod(p["true_az"] + par("azimuth_bias_deg") + noise_a, 360.0)
    az_m = np.where(az_m >= 360.0, 0.0, az_m)
    q = cfg.altitude_quantum_m
    alt_m = np.round(p["true_h"] / q) * q if q > 0 else p["true_h"].copy()
    lat_m, lon_m, _ = geodesy.polar_to_geodetic(par("lat_deg"), par("lon_deg"), par("height_m"),
                                                range_m, az_m, alt_m)
    # Misassociation: the label of another aircraft airborne at that moment.
    flight = chunk.cols[p["j"]]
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
                true_el=p["true_el"], outlier=outlier, misassociated=mis)


def simulate_scenario(config: ScenarioConfig) -> Scenario:
    """Simulate in memory: ``.plots`` (pyarrow Table), ``.sites``, ``.truth``, ``.radars``."""
    scenario = Scenario(config)
    scenario.plots    # generate now: callers expect the table in memory
    return scenario


def _atomic(path: Path, write) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def write_scenario(scenario: Scenario, outdir: Path) -> dict[str, Path]:
    """Write ``plots.parquet``, ``sites.csv`` and ``truth.json`` into ``outdir``.

    Each chunk of plots is one Parquet row group; if the plots are not in memory
    they are generated and streamed chunk by chunk, in bounded memory.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)

    def write_plots(tmp: Path):
        with pq.ParquetWriter(tmp, scenario._schema()) as writer:
            if scenario._plots is not None:
                offset = 0
                for n in scenario._chunk_rows:
                    writer.write_table(scenario._plots.slice(offset, n))
                    offset += n
            else:
                for table in scenario.iter_plot_chunks():
                    writer.write_table(table)

    def write_sites(tmp: Path):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["radar_id", "lat_deg", "lon_deg", "height_m", "name", "sac", "sic"])
            for i, r in enumerate(scenario.radars):
                w.writerow([r.radar_id, repr(r.lat_deg), repr(r.lon_deg), repr(r.height_m),
                            f"Simulated radar {r.radar_id}", SAC, i + 1])

    paths = {"plots": _atomic(outdir / "plots.parquet", write_plots)}
    if scenario._plots is None:
        scenario._plots_path = paths["plots"]
    paths["sites"] = _atomic(outdir / "sites.csv", write_sites)
    paths["truth"] = _atomic(outdir / "truth.json", lambda tmp: tmp.write_text(
        json.dumps(scenario.truth, indent=2) + "\n"))
    return paths


def simulate(outdir, **config_kwargs) -> Scenario:
    """Simulate with ``ScenarioConfig(**config_kwargs)`` and stream it to ``outdir``."""
    scenario = Scenario(ScenarioConfig(**config_kwargs))
    write_scenario(scenario, Path(outdir))
    return scenario
