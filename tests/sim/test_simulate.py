"""Tests of the radar-network simulator (pipeline.sim.scenario, pipeline.sim.traffic)."""
from __future__ import annotations

import csv
import json
import re
from dataclasses import fields

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline import geodesy
from pipeline.sim import (PLOT_SCHEMA, RadarTruth, ScenarioConfig, make_radars, simulate,
                               simulate_scenario, write_scenario)
from pipeline.sim.traffic import GEOD

SMALL = dict(n_radars=4, hours=0.1, n_aircraft_concurrent=80)
# Exact-test overrides: every kind of systematic error, on different radars.
OVERRIDES = [
    {"radar_index": 0, "azimuth_bias_deg": 3.5, "range_bias_m": -700.0, "time_offset_s": 1.25},
    {"radar_index": 1, "azimuth_bias_deg": -2.0, "range_bias_m": 450.0, "range_gain": 2e-4,
     "time_offset_s": -0.75},
    {"radar_id": "R03", "azimuth_bias_deg": 359.5 - 360.0, "range_bias_m": 0.0,
     "time_offset_s": 0.0},
]


def columns(table: pa.Table) -> dict[str, np.ndarray]:
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_timestamp(col.type):
            out[name] = col.cast(pa.int64()).to_numpy() / 1e6      # s since 1970
        elif pa.types.is_string(col.type):
            out[name] = np.array(col.to_pylist(), dtype=object)
        else:
            out[name] = col.to_numpy()
    return out


def per_plot(scenario, c, name):
    by_id = {r.radar_id: getattr(r, name) for r in scenario.radars}
    return np.array([by_id[x] for x in c["radar_id"]], dtype=float)


def site(scenario, c):
    return tuple(per_plot(scenario, c, n) for n in ("lat_deg", "lon_deg", "height_m"))


def wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def exact():
    """Noise-free, outlier-free, every plot detected, true values attached."""
    biases = OVERRIDES + [{"radar_index": i, "detection_probability": 1.0} for i in range(4)]
    sc = simulate_scenario(ScenarioConfig(**SMALL, seed=7, noise_free=True, truth_columns=True,
                                          biases=biases))
    return sc, columns(sc.plots)


@pytest.fixture(scope="module")
def noisy():
    sc = simulate_scenario(ScenarioConfig(**SMALL, seed=3, truth_columns=True,
                                          outlier_fraction=0.02, misassociation_fraction=0.02))
    return sc, columns(sc.plots)


def test_determinism(tmp_path):
    a, b, c = (simulate(tmp_path / d, seed=s, **SMALL) for d, s in (("a", 5), ("b", 5), ("c", 6)))
    for name in ("plots.parquet", "truth.json", "sites.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a/plots.parquet").read_bytes() != (tmp_path / "c/plots.parquet").read_bytes()
    assert a.truth["radars"] != c.truth["radars"]
    # In memory, and written from memory, the same bytes as streamed.
    m = simulate_scenario(ScenarioConfig(seed=5, **SMALL))
    assert m.plots.equals(a.plots)
    write_scenario(m, tmp_path / "m")
    assert (tmp_path / "m/plots.parquet").read_bytes() == (tmp_path / "a/plots.parquet").read_bytes()


def test_columns_types_and_order(noisy):
    sc, c = noisy
    table = sc.plots
    assert table.schema.field("time").type == pa.timestamp("us", tz="UTC")
    for f in PLOT_SCHEMA:
        assert table.schema.field(f.name).type == f.type
    assert table.num_rows > 5000 and table.num_rows == sc.counts["n_plots"]
    assert set(c["radar_id"]) <= {r.radar_id for r in sc.radars}
    assert all(re.fullmatch(r"[0-9A-F]{6}", a) for a in set(c["aircraft_id"]))
    assert len(set(sc.traffic.aircraft_ids)) == sc.traffic.n_flights
    assert np.all(np.diff(c["time"]) >= 0)
    assert np.all((c["azimuth_deg"] >= 0) & (c["azimuth_deg"] < 360))
    for name in ("range_m", "azimuth_deg", "altitude_m", "lat_deg", "lon_deg"):
        assert np.all(np.isfinite(c[name]))


def test_default_radars_and_truth(tmp_path):
    radars = make_radars(ScenarioConfig())
    assert [r.radar_id for r in radars] == [f"R{i:02d}" for i in range(1, 13)]
    az = np.array([r.azimuth_bias_deg for r in radars])
    rg = np.array([r.range_bias_m for r in radars])
    i5, i1000 = list(az).index(5.0), list(rg).index(1000.0)
    assert i5 != i1000
    big = np.abs(az) >= 1.0
    assert big.sum() == 5 and np.all(np.abs(az[big]) <= 5.0) and np.all(np.abs(az[~big]) <= 0.3)
    assert (np.abs(rg) >= 200).sum() == 4 and np.all(np.abs(rg) <= 1000.0)
    for r in radars:
        assert 4 <= r.scan_period_s <= 12 and 0 <= r.scan_phase_s < r.scan_period_s
        assert 0.85 <= r.detection_probability <= 0.98
        assert 30 <= r.range_noise_m <= 70 and 0.05 <= r.azimuth_noise_deg <= 0.1
        assert 250e3 <= r.max_range_m <= 450e3 and 50 <= r.height_m <= 500
        assert abs(r.time_offset_s) <= 1.5 and r.range_gain == 0.0
    lat = np.array([r.lat_deg for r in radars])
    lon = np.array([r.lon_deg for r in radars])
    i, j = np.triu_indices(12, 1)
    assert GEOD.inv(lon[i], lat[i], lon[j], lat[j])[2].min() >= 100e3

    sc = simulate(tmp_path, **SMALL)
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth == json.loads(json.dumps(sc.truth))
    for key in ("seed", "start_time", "hours", "n_radars", "n_aircraft", "n_plots",
                "n_outliers", "outlier_fraction", "misassociation_fraction", "radars"):
        assert key in truth
    assert truth["start_time"] == "2026-01-15T00:00:00Z"
    assert truth["n_plots"] == pq.read_metadata(tmp_path / "plots.parquet").num_rows
    assert [set(r) for r in truth["radars"]] == [{f.name for f in fields(RadarTruth)}] * 4
    with open(tmp_path / "sites.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["radar_id", "lat_deg", "lon_deg", "height_m", "name", "sac", "sic"]
    assert [int(r["sic"]) for r in rows] == [1, 2, 3, 4]
    assert [float(r["lat_deg"]) for r in rows] == [r["lat_deg"] for r in truth["radars"]]


def test_overrides_and_options():
    cfg = ScenarioConfig(n_radars=3, biases={"R02": {"azimuth_bias_deg": -1.5}})
    assert make_radars(cfg)[1].azimuth_bias_deg == -1.5
    free = make_radars(ScenarioConfig(n_radars=3, bias_free=True, noise_free=True))
    assert all(r.azimuth_bias_deg == r.range_bias_m == r.time_offset_s == r.range_noise_m
               == r.azimuth_noise_deg == 0.0 for r in free)
    with pytest.raises(ValueError):
        make_radars(ScenarioConfig(n_radars=3, biases=[{"radar_index": 5, "range_bias_m": 1.0}]))
    with pytest.raises(ValueError):
        make_radars(ScenarioConfig(n_radars=3, biases=[{"radar_index": 0, "azimuth_bais": 1.0}]))


def test_signs_exact(exact):
    """Noise-free: measured - true == bias exactly, true polar re-derived from truth."""
    sc, c = exact
    true_r, true_az, _ = geodesy.geodetic_to_polar(*site(sc, c), c["true_lat_deg"],
                                                   c["true_lon_deg"], c["true_height_m"])
    gain = per_plot(sc, c, "range_gain")
    d_range = c["range_m"] - true_r * (1 + gain)
    d_az = wrap180(c["azimuth_deg"] - true_az)
    assert np.abs(d_range - per_plot(sc, c, "range_bias_m")).max() < 1e-6
    assert np.abs(d_az - per_plot(sc, c, "azimuth_bias_deg")).max() < 1e-9
    d_t = c["time"] - c["true_time"]
    assert np.abs(d_t - per_plot(sc, c, "time_offset_s")).max() < 1.01e-6
    for rid, bias in (("R01", 3.5), ("R02", -2.0), ("R03", -0.5)):
        assert np.allclose(d_az[c["radar_id"] == rid], bias, atol=1e-9)
    # The geographic form is the measured polar placed with the reported altitude.
    r2, az2, _ = geodesy.geodetic_to_polar(*site(sc, c), c["lat_deg"], c["lon_deg"], c["altitude_m"])
    assert np.abs(r2 - c["range_m"]).max() < 1e-3
    assert np.abs(wrap180(az2 - c["azimuth_deg"])).max() < 1e-7
    assert not c["is_outlier"].any()


def test_geographic_equals_truth_without_errors():
    sc = simulate_scenario(ScenarioConfig(**SMALL, bias_free=True, noise_free=True,
                                          altitude_quantum_m=0.0, truth_columns=True))
    c = columns(sc.plots)
    assert np.array_equal(c["time"], c["true_time"])
    assert np.abs(c["lat_deg"] - c["true_lat_deg"]).max() < 1e-8     # ~1 mm
    assert np.abs(c["lon_deg"] - c["true_lon_deg"]).max() < 1e-8
    assert np.abs(c["range_m"] - c["true_range_m"]).max() < 1e-6


def test_scan_timing(exact):
    sc, c = exact
    start_s = sc.config.start_time.timestamp()
    period = per_plot(sc, c, "scan_period_s")
    # The beam points at the true azimuth at the true time (us rounding of the time).
    beam = 360.0 * (c["true_time"] - start_s - per_plot(sc, c, "scan_phase_s")) / period
    assert np.abs(wrap180(beam - c["true_azimuth_deg"])).max() < 1e-3
    # Successive plots of one aircraft by one radar: one scan apart (Pd = 1 here).
    key = np.char.add(c["radar_id"].astype(str), c["aircraft_id"].astype(str))
    order = np.lexsort((c["time"], key))
    same = key[order][1:] == key[order][:-1]
    ratio = (np.diff(c["time"][order]) / period[order][1:])[same]
    assert same.sum() > 1000
    assert np.all(np.abs(ratio - 1.0) < 0.1) and abs(np.median(ratio) - 1.0) < 0.005


def test_time_offsets_in_stamps():
    """Without truth columns: the beam is at the plot's azimuth at stamp - offset."""
    biases = [{"radar_index": i, "time_offset_s": o} for i, o in enumerate((1.4, -1.1, 0.3))]
    sc = simulate_scenario(ScenarioConfig(n_radars=3, hours=0.05, n_aircraft_concurrent=60,
                                          bias_free=True, noise_free=True, biases=biases))
    c = columns(sc.plots)
    t_true = c["time"] - sc.config.start_time.timestamp() - per_plot(sc, c, "time_offset_s")
    beam = 360.0 * (t_true - per_plot(sc, c, "scan_phase_s")) / per_plot(sc, c, "scan_period_s")
    assert len(t_true) > 500
    assert np.abs(wrap180(beam - c["azimuth_deg"])).max() < 1e-3
    # Ignoring the offset would be off by up to 1.4 s of beam rotation.
    beam_wrong = beam + 360.0 * per_plot(sc, c, "time_offset_s") / per_plot(sc, c, "scan_period_s")
    assert np.abs(wrap180(beam_wrong - c["azimuth_deg"])).max() > 10.0


def test_coverage(exact):
    sc, c = exact
    assert np.all(c["true_range_m"] <= per_plot(sc, c, "max_range_m"))
    assert np.all((c["true_elevation_deg"] >= 0.0) & (c["true_elevation_deg"] <= 40.0))
    free = simulate_scenario(ScenarioConfig(**SMALL, bias_free=True, noise_free=True))
    f = columns(free.plots)
    assert np.all(f["range_m"] <= per_plot(free, f, "max_range_m"))
    # Coverage is used: some aircraft are beyond one radar's range but seen by another.
    assert c["true_range_m"].max() > 0.8 * min(r.max_range_m for r in sc.radars)


def test_altitude_quantised(noisy):
    _, c = noisy
    steps = c["altitude_m"] / 7.62
    assert np.abs(steps - np.round(steps)).max() < 1e-9
    assert np.abs(c["altitude_m"] - c["true_height_m"]).max() <= 3.81 + 1e-9
    assert 3000 - 4 <= c["altitude_m"].min() and c["altitude_m"].max() <= 12500 + 4


def test_noise_outliers_misassociation(noisy):
    sc, c = noisy
    true_r = c["true_range_m"] * (1 + per_plot(sc, c, "range_gain")) + per_plot(sc, c, "range_bias_m")
    e_r = c["range_m"] - true_r
    e_az = wrap180(c["azimuth_deg"] - c["true_azimuth_deg"] - per_plot(sc, c, "azimuth_bias_deg"))
    good, out = ~c["is_outlier"], c["is_outlier"]
    assert 0.01 < out.mean() < 0.03 and out.sum() == sc.counts["n_outliers"]
    for rid in set(c["radar_id"]):
        m = good & (c["radar_id"] == rid)
        r = next(x for x in sc.radars if x.radar_id == rid)
        assert abs(e_r[m].std() / r.range_noise_m - 1) < 0.1
        assert abs(e_az[m].std() / r.azimuth_noise_deg - 1) < 0.1
    gross = np.maximum(np.abs(e_r[out]) / 1000.0, np.abs(e_az[out]) / 0.5)
    assert np.all(gross > 0.8)
    mis = c["is_misassociated"]
    assert 0.01 < mis.mean() < 0.03
    assert np.all(c["aircraft_id"][mis] != c["true_aircraft_id"][mis])
    assert np.all(c["aircraft_id"][~mis] == c["true_aircraft_id"][~mis])
    assert set(c["aircraft_id"][mis]) <= set(sc.traffic.aircraft_ids)


def test_traffic_kinematics():
    sc = simulate_scenario(ScenarioConfig(n_radars=1, hours=0.2, n_aircraft_concurrent=60))
    tr = sc.traffic
    assert np.all((tr.speed_ms >= 180) & (tr.speed_ms <= 260))
    airborne = [((tr.start_s <= t) & (tr.end_s >= t)).sum() for t in (0, 300, 700)]
    assert all(40 <= n <= 80 for n in airborne)
    chunk = next(tr.chunks(720))
    assert np.all((chunk.h_m[chunk.alive] >= 3000) & (chunk.h_m[chunk.alive] <= 12500))
    # A straight leg is one geodesic: its end-to-end geodesic length is the path length.
    turn = np.abs(wrap180(np.diff(chunk.piece_az_deg, axis=0)))
    valid = chunk.valid_interval()
    checked = 0
    for j in range(chunk.cols.size):
        straight = (turn[:, j] < 0.5) & valid[1:, j] & valid[:-1, j]
        run = np.flatnonzero(np.diff(np.concatenate([[0], straight.astype(int), [0]])))
        starts, ends = run[::2], run[1::2]
        if len(starts) and (ends - starts).max() >= 120:
            k = np.argmax(ends - starts)
            k0, k1 = starts[k], ends[k] + 1
            d = GEOD.inv(chunk.lon_deg[k0, j], chunk.lat_deg[k0, j],
                         chunk.lon_deg[k1, j], chunk.lat_deg[k1, j])[2]
            assert abs(d - chunk.speed_ms[j] * (k1 - k0)) < 1e-3
            checked += 1
    assert checked > 10
    in_turn = turn[valid[1:] & valid[:-1] & (turn > 0.5)]
    assert in_turn.size and np.all((in_turn >= 0.99) & (in_turn <= 3.01))
    # Vertical speeds between 5 and 15 m/s when not level.
    vz = np.abs(np.diff(chunk.h_m, axis=0))[valid]
    assert np.all((vz < 1e-6) | ((vz > 0.0) & (vz <= 15.0 + 1e-9)))


def test_trajectories_do_not_depend_on_chunking():
    def true_times(chunk_s):
        biases = [{"radar_index": i, "detection_probability": 1.0} for i in range(2)]
        sc = simulate_scenario(ScenarioConfig(n_radars=2, hours=0.05, n_aircraft_concurrent=40,
                                              chunk_s=chunk_s, truth_columns=True, biases=biases))
        c = columns(sc.plots)
        assert np.all(np.diff(c["time"]) >= 0)     # sorted across chunk boundaries too
        return np.sort(c["true_time"]), np.sort(c["true_lat_deg"])
    a, b = true_times(1800), true_times(37)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_default_hour(tmp_path):
    # Not timed: a wall-clock bound in a test measures the machine's load, not the simulator.
    sc = simulate(tmp_path)
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["n_radars"] == 12 and len(set(sc.plots.column("radar_id").to_pylist())) == 12
    assert 5.0 in [r["azimuth_bias_deg"] for r in truth["radars"]]
    assert 1000.0 in [r["range_bias_m"] for r in truth["radars"]]
    assert truth["n_plots"] > 200_000
