"""Heights from ADS-B: pressure-only plots placed at their aircraft's interpolated ADS-B height
(gap limit, id normalisation), and the height model fitted to (pressure altitude, geometric height)."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.estimate import adsb_heights, heights
from pipeline.estimate.heights import HeightModel
from pipeline.settings import RunSettings
from pipeline.store import adsb as adsb_store
from pipeline.store.db import connect
from conftest import ingest_tables

T0 = dt.datetime(2026, 3, 1, 12, 0, 0, tzinfo=dt.timezone.utc)
SITES = pa.table({"radar_id": ["R1", "R2"], "lat_deg": [50.0, 50.5], "lon_deg": [8.0, 8.5],
                  "height_m": [100.0, 120.0]})


def _ts(seconds):
    return pa.array([T0 + dt.timedelta(seconds=float(s)) for s in seconds], pa.timestamp("us", tz="UTC"))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Pressure-only plots of two aircraft and, for one, ADS-B heights with a 16-s gap."""
    folder = tmp_path_factory.mktemp("adsbh")
    # aircraft "abc123 " (a lower-case, padded Mode S address) and one without ADS-B
    t_plot = [1.0, 2.5, 4.0, 10.0, 1.0]
    plots = pa.table({
        "radar_id": ["R1", "R1", "R2", "R1", "R1"],
        "aircraft_id": ["abc123 ", "abc123 ", "ABC123", "abc123 ", "DEF456"],
        "time": _ts(t_plot), "range_m": [60e3, 61e3, 62e3, 63e3, 70e3],
        "azimuth_deg": [10.0, 11.0, 12.0, 13.0, 90.0],
        "pressure_altitude_ft": [30000.0] * 5})
    db = folder / "h.duckdb"
    ingest_tables(db, plots, SITES, folder)
    adsb = pa.table({"aircraft_id": ["ABC123"] * 4, "time": _ts([0.0, 4.0, 20.0, 30.0]),
                     "lat_deg": [50.2] * 4, "lon_deg": [8.2] * 4,
                     "geometric_altitude_m": [9000.0, 9040.0, 9100.0, 9200.0],
                     "pressure_altitude_ft": [30000.0] * 4, "nacp": pa.array([9] * 4, pa.int16())})
    pq.write_table(adsb, folder / "adsb.parquet")
    adsb_store.ingest_adsb(db, [str(folder / "adsb.parquet")])
    return db


def _placed(db, settings):
    con = connect(db, read_only=True)
    try:
        heights.register_sql(con, HeightModel())
        n = adsb_heights.register(con, settings)
        rows = con.execute("SELECT radar_id, aircraft_id, epoch_us(time) * 1e-6 - ?, "
                           "plot_height_m(altitude_m, pressure_altitude_ft) FROM plots ORDER BY 2, 3, 1",
                           [T0.timestamp()]).fetchall()
        isa = con.execute("SELECT pressure_height_m(30000.0, 1013.25, 0.0, 0.0)").fetchall()[0][0]
    finally:
        con.close()
    return n, rows, isa


def test_pressure_only_plots_placed_by_interpolated_adsb_height(store):
    n, rows, isa = _placed(store, RunSettings(adsb_max_gap_s=10.0))
    got = {(r[1].strip().upper(), round(r[2], 3), r[0]): r[3] for r in rows}
    # t = 1 and 2.5 s: between the reports at 0 s (9000 m) and 4 s (9040 m), whatever case the id has
    assert got[("ABC123", 1.0, "R1")] == pytest.approx(9010.0, abs=1e-6)
    assert got[("ABC123", 2.5, "R1")] == pytest.approx(9025.0, abs=1e-6)
    # a report at the plot's very time: its height as it is
    assert got[("ABC123", 4.0, "R2")] == pytest.approx(9040.0, abs=1e-6)
    # t = 10 s: the bracket 4..20 s is 16 s long, beyond the gap limit: the height model places it
    assert got[("ABC123", 10.0, "R1")] == pytest.approx(isa, abs=1e-6)
    # no ADS-B for the aircraft: the height model
    assert got[("DEF456", 1.0, "R1")] == pytest.approx(isa, abs=1e-6)
    assert n == 3 and abs(isa - 9000.0) > 50


def test_gap_limit_is_the_setting(store):
    n, rows, _ = _placed(store, RunSettings(adsb_max_gap_s=20.0))
    got = {(r[1].strip().upper(), round(r[2], 3)): r[3] for r in rows}
    assert n == 4
    assert got[("ABC123", 10.0)] == pytest.approx(9040.0 + 60.0 * 6.0 / 16.0, abs=1e-6)


def test_the_view_keeps_the_stores_rows_and_columns(store):
    con = connect(store, read_only=True)
    try:
        before = con.execute("SELECT count(*), count(altitude_m) FROM plots").fetchall()[0]
        cols = [c[0] for c in con.execute("DESCRIBE plots").fetchall()]
        heights.register_sql(con, HeightModel())
        adsb_heights.register(con, RunSettings())
        adsb_heights.register(con, RunSettings())        # twice on one connection: no recursion
        after = con.execute("SELECT count(*), count(altitude_m) FROM plots").fetchall()[0]
        assert [c[0] for c in con.execute("DESCRIBE plots").fetchall()] == cols
    finally:
        con.close()
    assert before == (5, 0) and after == (5, 3)


def _pairs(model: HeightModel, n_aircraft=60, per=40, seed=0, sigma_m=10.0):
    rng = np.random.default_rng(seed)
    ac = np.repeat(np.arange(n_aircraft), per)
    lat = model.ref_lat_deg + rng.uniform(-1.5, 1.5, n_aircraft)[ac] + rng.normal(0, 0.05, ac.size)
    lon = model.ref_lon_deg + rng.uniform(-2.5, 2.5, n_aircraft)[ac] + rng.normal(0, 0.05, ac.size)
    t = model.ref_time_s + rng.uniform(-1800, 1800, ac.size)
    ft = np.round(rng.uniform(2000, 40000, ac.size) / 25) * 25
    h = model.height_m(ft, lat, lon, t) + rng.normal(0, sigma_m, ac.size) + rng.normal(0, 3.0, n_aircraft)[ac]
    h[rng.random(ac.size) < 0.01] += 500.0        # a few gross errors
    return adsb_heights.HeightPairs(ac, t, lat, lon, ft, h)


def test_height_model_fit_recovers_a_simulated_atmosphere():
    truth = HeightModel(qnh_hpa=1022.0, isa_deviation_k=8.0, geoid_offset_m=40.0,
                        qnh_gradient_east_hpa_per_100km=0.8, qnh_gradient_north_hpa_per_100km=-0.5,
                        qnh_rate_hpa_per_h=-0.6, isa_deviation_gradient_east_k_per_100km=-0.4,
                        isa_deviation_gradient_north_k_per_100km=0.6, isa_deviation_rate_k_per_h=0.5,
                        ref_lat_deg=50.0, ref_lon_deg=8.0, ref_time_s=1.77e9)
    pairs = _pairs(truth)
    start = HeightModel(geoid_offset_m=40.0, ref_lat_deg=50.0, ref_lon_deg=8.0, ref_time_s=1.77e9)
    model, names, cov, scale = adsb_heights.fit_height_model(pairs, start)
    assert list(names) == list(adsb_heights.FIT_NAMES)
    sigma = np.sqrt(np.diag(cov))
    err = np.array([getattr(model, n) - getattr(truth, n) for n in names])
    assert abs(err[0]) < 0.3 and abs(err[1]) < 0.5                     # hPa, K
    assert np.all(np.abs(err) < 4 * sigma), dict(zip(names, zip(err, sigma)))
    assert sigma[0] < 0.3 and 5.0 < scale < 15.0


def test_height_model_fit_uniform_when_the_data_span_little():
    truth = HeightModel(qnh_hpa=1005.0, isa_deviation_k=-6.0, ref_lat_deg=50.0, ref_lon_deg=8.0,
                        ref_time_s=1.77e9)
    pairs = _pairs(truth, seed=1)
    keep = np.abs(pairs.time_s - truth.ref_time_s) < 300           # ten minutes only
    sub = adsb_heights.HeightPairs(*(getattr(pairs, f)[keep] for f in (
        "aircraft", "time_s", "lat_deg", "lon_deg", "pressure_altitude_ft", "geometric_altitude_m")))
    model, names, _, _ = adsb_heights.fit_height_model(sub, HeightModel(ref_lat_deg=50.0, ref_lon_deg=8.0,
                                                                        ref_time_s=1.77e9))
    assert not any("rate" in n for n in names)
    assert model.qnh_hpa == pytest.approx(1005.0, abs=0.5) and model.isa_deviation_k == pytest.approx(-6.0, abs=0.8)
