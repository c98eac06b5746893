"""Real-world effects of the simulator, each checked against the physics modules."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.estimate import atmosphere as atm
from pipeline.estimate import refraction as rf
from pipeline.sim import ScenarioConfig, simulate, simulate_scenario
from tests.conftest import cli

EXACT = dict(n_radars=4, hours=0.08, n_aircraft_concurrent=60, seed=5, noise_free=True,
             bias_free=True, truth_columns=True, altitude_quantum_m=0.0)


def _cols(sc, *names):
    t = sc.plots
    return [np.array(t.column(n).to_pylist()) if n.endswith("_id") else t.column(n).to_numpy(
        zero_copy_only=False) for n in names]


def test_defaults_are_the_papers_case():
    c = ScenarioConfig()
    assert (c.pressure_altitude, c.refraction_n0, c.transponder_delay_sigma_m, c.atmosphere) == \
        (False, 0.0, 0.0, None)
    sc = simulate_scenario(ScenarioConfig(**EXACT))
    rng, true_r, alt, h = _cols(sc, "range_m", "true_range_m", "altitude_m", "true_height_m")
    assert np.array_equal(rng, true_r) and np.array_equal(alt, h)
    assert "pressure_altitude_ft" not in sc.plots.column_names


def test_refraction_excess_is_the_modules():
    sc = simulate_scenario(ScenarioConfig(**EXACT, refraction_n0=315.0))
    radar, rng, true_r, az, h, el = _cols(sc, "radar_id", "range_m", "true_range_m", "true_azimuth_deg",
                                         "true_height_m", "true_elevation_deg")
    sites = {r.radar_id: r for r in sc.radars}
    lat0 = np.array([sites[x].lat_deg for x in radar])
    h0 = np.array([sites[x].height_m for x in radar])
    expected = rf.slant_excess_m(true_r, h0, h, rf.euler_radius_m(lat0, az))
    excess = rng - true_r
    np.testing.assert_allclose(excess, expected, atol=1e-6)
    low = (el < 1.5) & (true_r > 200e3)
    assert low.sum() > 50 and np.all((excess[low] > 30.0) & (excess[low] < 90.0))
    assert np.all(excess[el > 20.0] < 6.0) and np.all(excess > 0.0)


def test_transponder_offsets_are_per_aircraft_and_recorded(tmp_path):
    simulate(tmp_path, **EXACT, transponder_delay_sigma_m=25.0)
    t = pq.read_table(tmp_path / "plots.parquet")
    truth = json.loads((tmp_path / "truth.json").read_text())
    offsets = truth["effects"]["transponder"]["range_offset_m"]
    d = t.column("range_m").to_numpy() - t.column("true_range_m").to_numpy()
    ac = np.array(t.column("true_aircraft_id").to_pylist())
    # Every radar sees the same aircraft offset, the one truth.json records.
    np.testing.assert_allclose(d, [offsets[a] for a in ac], atol=1e-6)
    v = np.array(list(offsets.values()))
    lim = 299_792_458.0 * 0.5e-6 / 2.0
    assert lim == pytest.approx(74.95, abs=0.01) and np.all(np.abs(v) <= lim)
    assert 20.0 < v.std() < 30.0 and len(v) > 50
    assert len(set(np.round(d, 6))) == len(set(ac))


def test_pressure_altitude_through_the_atmosphere(tmp_path):
    cfg = ScenarioConfig(**{**EXACT, "altitude_quantum_m": 25 * atm.FT_M}, realistic=True,
                         refraction_n0=0.0, transponder_delay_sigma_m=0.0)
    sc = simulate_scenario(cfg)
    alt, ft, h, lat, lon, t = _cols(sc, "altitude_m", "pressure_altitude_ft", "true_height_m",
                                    "true_lat_deg", "true_lon_deg", "true_time")
    assert np.all(np.isnan(alt.astype(float)))
    assert np.all(np.mod(ft, 25.0) == 0.0)
    # Back through the true atmosphere: the true height within the 25-ft quantum (12.5 ft, x ~1.05).
    t_s = (t.astype("datetime64[us]").astype(np.int64) * 1e-6
           - cfg.start_time.timestamp())
    back = sc.height_model.height_m(ft, lat, lon, t_s)
    assert np.max(np.abs(back - h)) < 12.5 * atm.FT_M * 1.1
    # The realistic day (QNH +10 hPa, dT +10 K, geoid +15 m): far above the pressure altitude.
    high = ft > 30000
    lift = h[high] - ft[high] * atm.FT_M
    assert np.all((lift > 300.0) & (lift < 700.0)) and 400.0 < np.median(lift) < 600.0
    qnh, dt_k = sc.height_model.fields_at(lat, lon, t_s)
    assert np.ptp(qnh) > 1.0 and np.ptp(dt_k) > 1.0          # gradients and drift are there


def test_cli_realistic_switch_and_single_options(tmp_path):
    r = cli("simulate", tmp_path / "a", "--radars", "4", "--hours", "0.05", "--aircraft", "40", "--realistic")
    assert r.returncode == 0, r.stderr
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())
    eff = truth["effects"]
    assert eff["pressure_altitude"] and eff["refraction"]["n0"] == 315.0
    assert eff["transponder"]["sigma_m"] == 25.0 and eff["atmosphere"]["isa_deviation_k"] == 10.0
    assert truth["speed_change_fraction"] == 0.04
    assert "pressure_altitude_ft" in pq.read_schema(tmp_path / "a" / "plots.parquet").names
    r = cli("simulate", tmp_path / "b", "--radars", "4", "--hours", "0.05", "--aircraft", "40",
            "--refraction-n0", "300", "--pressure-altitude", "--qnh-hpa", "1000")
    assert r.returncode == 0, r.stderr
    eff = json.loads((tmp_path / "b" / "truth.json").read_text())["effects"]
    assert eff["refraction"]["n0"] == 300.0 and eff["transponder"]["sigma_m"] == 0.0
    assert eff["atmosphere"]["qnh_hpa"] == 1000.0 and eff["atmosphere"]["isa_deviation_k"] == 0.0
