"""Simulated ADS-B (`simulate --adsb FRACTION`): who is equipped, GNSS time, noise by NACp."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import cli
from pipeline import geodesy
from pipeline import sim
from pipeline.sim.adsb import EPU_M, adsb_reports

CFG = dict(seed=5, n_radars=3, hours=0.1, n_aircraft_concurrent=80, truth_columns=True,
           start_time=dt.datetime(2026, 1, 15, 6, tzinfo=dt.timezone.utc))


@pytest.fixture(scope="module")
def scene():
    s = sim.simulate_scenario(sim.ScenarioConfig(**CFG))
    return s, adsb_reports(s, 0.6)


def test_share_of_aircraft_and_report_rate(scene):
    s, a = scene
    flights = set(s.plots.column("true_aircraft_id").to_pylist())
    equipped = set(a.column("aircraft_id").to_pylist())
    assert equipped <= set(s.traffic.aircraft_ids)
    share = len(equipped & flights) / len(flights)
    assert 0.45 < share < 0.75
    # once a second, at a fixed phase per aircraft
    for ac in list(equipped)[:20]:
        t = a.filter(np.array(a.column("aircraft_id").to_pylist()) == ac).column("time").cast("int64").to_numpy()
        assert np.all(np.diff(t) == 1_000_000)
    # deterministic, and independent of the plots' random streams
    again = adsb_reports(sim.Scenario(sim.ScenarioConfig(**CFG)), 0.6)
    assert again.equals(a)


def test_position_noise_follows_nacp(scene):
    _, a = scene
    d = a.to_pydict()
    lat, lon, h = (np.array(d[k]) for k in ("lat_deg", "lon_deg", "geometric_altitude_m"))
    tlat, tlon, th = (np.array(d[k]) for k in ("true_lat_deg", "true_lon_deg", "true_height_m"))
    e, n, u = geodesy.ecef_to_enu(*geodesy.geodetic_to_ecef(lat, lon, h), tlat, tlon, th)
    radius = np.hypot(e, n)
    nacp = np.array(d["nacp"])
    for level, epu in EPU_M.items():
        sel = nacp == level
        if sel.sum() < 500:
            continue
        assert np.quantile(radius[sel], 0.95) == pytest.approx(epu, rel=0.1), level
    assert np.std(u) == pytest.approx(10.0, rel=0.1)
    assert set(d["nic"]) == {8} and set(d["nucp"]) == {None}


def test_time_is_true_time(scene):
    """ADS-B true positions, interpolated at a plot's true time, are where the plot truly was:
    the reports carry GNSS time (an offset of 1 s would move them ~250 m)."""
    s, a = scene
    p = s.plots.to_pydict()
    ids = np.array(a.column("aircraft_id").to_pylist())
    t = a.column("time").cast("int64").to_numpy() / 1e6
    tlat = a.column("true_lat_deg").to_numpy()
    errors = []
    for ac in list(set(ids))[:15]:
        sel = ids == ac
        mine = np.array(p["true_aircraft_id"]) == ac
        pt = np.array([x.timestamp() for x in np.array(p["true_time"], dtype=object)[mine]])
        inside = (pt > t[sel][0]) & (pt < t[sel][-1])
        lat_i = np.interp(pt[inside], t[sel], tlat[sel])
        errors.append(np.abs(lat_i - np.array(p["true_lat_deg"])[mine][inside]) * 111e3)
    err = np.concatenate(errors)
    assert len(err) > 100 and np.median(err) < 2.0


def test_cli_simulate_adsb(tmp_path):
    r = cli("simulate", tmp_path / "s", "--radars", 2, "--hours", 0.02, "--aircraft", 20, "--adsb", 0.5)
    assert r.returncode == 0, r.stderr
    a = pq.read_table(tmp_path / "s" / "adsb.parquet")
    assert a.num_rows > 100 and a.column_names[:6] == [
        "aircraft_id", "time", "lat_deg", "lon_deg", "geometric_altitude_m", "pressure_altitude_ft"]
    r = cli("simulate", tmp_path / "t", "--adsb", 1.5)
    assert r.returncode == 2 and "--adsb 1.5" in r.stderr
