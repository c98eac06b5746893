"""The height model's gradients and rates: SQL equals Python, recovery from the fragments, and the
priors of what the fragments do not determine widening the biases' standard errors."""
from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pytest

from pipeline import geodesy
from pipeline import sim
from pipeline.estimate import heights, joint
from pipeline.estimate.anchors import Anchors, HeightAnchor
from pipeline.estimate.heights import HeightModel
from pipeline.estimate.model import Network
from pipeline.settings import RunSettings
from pipeline.store import ingest
from pipeline.store.sites import Site
from tests.estimate.test_solve_joint import _calibrate

WEATHER = dict(qnh_hpa=1021.0, isa_deviation_k=8.0, geoid_offset_m=14.0, qnh_gradient_east_hpa_per_100km=0.8,
               qnh_gradient_north_hpa_per_100km=-0.5, qnh_rate_hpa_per_h=-0.6,
               isa_deviation_gradient_east_k_per_100km=-0.4, isa_deviation_gradient_north_k_per_100km=0.6,
               isa_deviation_rate_k_per_h=0.5, ref_lat_deg=55.0, ref_lon_deg=37.0, ref_time_s=1.7e9)


def _network():
    return Network([Site("R1", 54.0, 35.0, 200.0), Site("R2", 56.5, 39.5, 100.0), Site("R3", 55.0, 37.0, 0.0)])


def _plots(n=400, seed=1):
    rng = np.random.default_rng(seed)
    return {"ridx": rng.integers(0, 3, n), "range_m": rng.uniform(5e3, 4e5, n),
            "azimuth_deg": rng.uniform(0.0, 360.0, n), "time_s": 1.7e9 + rng.uniform(-3600.0, 3600.0, n),
            "ft": rng.uniform(-500.0, 45000.0, n)}


def _sql_heights(model, net, p):
    con = duckdb.connect()
    heights.register_sql(con, model, net)
    con.register("p", pa.table({"i": np.arange(len(p["ft"])), "radar_id": np.array(net.radar_ids)[p["ridx"]],
                                "range_m": p["range_m"], "azimuth_deg": p["azimuth_deg"],
                                "time_s": p["time_s"], "ft": p["ft"]}))
    rows = con.execute("SELECT plot_height_m(NULL::DOUBLE, ft, hs, range_m, azimuth_deg, time_s), "
                       "plot_height_m(1234.5, ft, hs, range_m, azimuth_deg, time_s) "
                       "FROM p LEFT JOIN height_model_sites_of() hs USING (radar_id) ORDER BY i").fetchall()
    return np.array(rows, dtype=float)


def test_sql_height_model_with_gradients_equals_the_python():
    net, p = _network(), _plots()
    model = HeightModel(**WEATHER)
    got = _sql_heights(model, net, p)
    az = np.radians(p["azimuth_deg"])
    want = heights.polar_height_m(model, heights.site_terms(model, net), p["ft"], p["ridx"],
                                  p["range_m"] * np.sin(az), p["range_m"] * np.cos(az), p["time_s"])
    np.testing.assert_allclose(got[:, 0], want, atol=1e-6)
    assert np.all(got[:, 1] == 1234.5)                       # a geometric height bypasses the model
    # The fields vary: tens of metres of height between the plots of one flight level.
    uniform = HeightModel(**{k: v for k, v in WEATHER.items() if "gradient" not in k and "rate" not in k})
    assert np.max(np.abs(want - uniform.height_m(p["ft"]))) > 30.0


def test_radar_polar_place_is_close_to_the_plots_true_place():
    """The macro takes a gradient at site + slant range along azimuth (no geodesy): against the
    model at each plot's exact WGS84 place (ground-level placement), well under a metre of height."""
    net, p = _network(), _plots()
    model = HeightModel(**WEATHER)
    az = np.radians(p["azimuth_deg"])
    polar = heights.polar_height_m(model, heights.site_terms(model, net), p["ft"], p["ridx"],
                                   p["range_m"] * np.sin(az), p["range_m"] * np.cos(az), p["time_s"])
    lat0 = np.array([s.lat_deg for s in net.sites])[p["ridx"]]
    lon0 = np.array([s.lon_deg for s in net.sites])[p["ridx"]]
    x, y, z = geodesy.enu_to_ecef(p["range_m"] * np.sin(az), p["range_m"] * np.cos(az), 0.0 * az, lat0, lon0, 0.0)
    lat, lon, _ = geodesy.ecef_to_geodetic(x, y, z)
    exact = model.height_m(p["ft"], lat, lon, p["time_s"])
    assert np.max(np.abs(polar - exact)) < 1.0


def test_non_uniform_model_needs_the_network():
    with pytest.raises(ValueError):
        heights.register_sql(duckdb.connect(), HeightModel(qnh_gradient_east_hpa_per_100km=1.0))


def test_height_shift_of_a_gradient_is_the_sql_replacement():
    """The solve's height change for a gradient step equals the SQL's re-placement of a plot."""
    net, p = _network(), _plots(n=50, seed=2)
    model = HeightModel(**WEATHER)
    net.height_model = model
    az = np.radians(p["azimuth_deg"])
    place = np.stack([p["ridx"].astype(float), p["range_m"] * np.sin(az), p["range_m"] * np.cos(az),
                      p["time_s"]], -1)
    names = ["qnh_gradient_north_hpa_per_100km", "isa_deviation_rate_k_per_h"]
    shift = joint.height_shift_m(net, names, [0.3, -0.7], p["ft"], np.ones(len(p["ft"])), place)
    moved = HeightModel(**{**WEATHER, "qnh_gradient_north_hpa_per_100km": -0.2, "isa_deviation_rate_k_per_h": -0.2})
    np.testing.assert_allclose(shift, _sql_heights(moved, net, p)[:, 0] - _sql_heights(model, net, p)[:, 0],
                               atol=1e-6)


def test_injected_qnh_gradient_and_isa_rate_recovered_within_three_sigma(tmp_path):
    """A strong QNH gradient (5 hPa/100 km) and ISA-deviation rate (8 K/h) in a seeded eight-radar
    half hour of pressure-only plots; the run starts from zero for both.  The parameters the world
    does not have are given as known (an anchor at zero), the priors of the two widened (10 hPa/100 km,
    20 K/h) so that the fragments decide.  Measured: 5.90 +- 1.41 hPa/100 km and 5.74 +- 1.78 K/h."""
    sim.simulate(tmp_path, seed=3, n_radars=8, hours=0.5, n_aircraft_concurrent=120, pressure_altitude=True,
                 atmosphere={"qnh_gradient_east_hpa_per_100km": 5.0, "isa_deviation_rate_k_per_h": 8.0})
    db = tmp_path / "s.duckdb"
    ingest.ingest(db, [str(tmp_path / "plots.parquet")], tmp_path / "sites.csv")
    settings = RunSettings(refractivity_n0=0.0, transponder_sigma_m=0.0, qnh_gradient_prior_sigma_hpa_per_100km=10.0,
                           isa_deviation_rate_prior_sigma_k_per_h=20.0)
    known = ["geoid_offset_m", "isa_deviation_gradient_east_k_per_100km",
             "isa_deviation_gradient_north_k_per_100km", "qnh_rate_hpa_per_h"]
    out = _calibrate(db, settings, Anchors(height=[HeightAnchor(known, np.zeros(4), np.eye(4) * 1e-6)]))
    inc, hm = out.increment, out.network.height_model
    for name, true in (("qnh_gradient_east_hpa_per_100km", 5.0), ("isa_deviation_rate_k_per_h", 8.0)):
        est, sig = getattr(hm, name), inc.global_sigma(name)
        assert abs(est - true) < 3.0 * sig, (name, est, sig)
        assert true > 3.0 * sig, (name, est, sig)            # zero (the start) would be rejected
    assert abs(hm.qnh_gradient_north_hpa_per_100km) < 3.0 * inc.global_sigma("qnh_gradient_north_hpa_per_100km")


def test_a_parameter_held_by_its_prior_widens_the_bias_sigmas(tmp_path):
    """Same store, the height model at the world's true uniform values, the fragments made unable to
    determine any of it (limits of 1e-9): with no priors every parameter is fixed at its setting;
    with QNH's prior of 10 hPa QNH stays in the solve, held near its setting.  The range biases'
    standard errors include it; QNH is reported with source 'prior' and a sigma no wider than its
    prior."""
    sim.simulate(tmp_path, seed=2, n_radars=6, hours=0.25, n_aircraft_concurrent=80, pressure_altitude=True,
                 atmosphere={"qnh_hpa": 1018.0, "isa_deviation_k": 5.0})
    db = tmp_path / "s.duckdb"
    ingest.ingest(db, [str(tmp_path / "plots.parquet")], tmp_path / "sites.csv")
    fields = RunSettings.__dataclass_fields__
    zero = {f: 0.0 for f in fields if "_prior_sigma_" in f}
    base = dict(refractivity_n0=0.0, transponder_sigma_m=0.0, qnh_hpa=1018.0, isa_deviation_k=5.0,
                **{f: 1e-9 for f in fields if f.startswith("max_sigma_") and f not in ("max_sigma_azimuth_deg",
                                                                                       "max_sigma_range_m")})
    known = _calibrate(db, RunSettings(**base, **zero))
    held = _calibrate(db, RunSettings(**base, **{**zero, "qnh_prior_sigma_hpa": 10.0}))
    assert known.increment.global_names == [] and held.increment.global_names == ["qnh_hpa"]
    assert joint.source_of(held.increment.global_names, held.increment.fixed_globals, "qnh_hpa") == "prior"
    assert 0.5 < held.increment.global_sigma("qnh_hpa") <= 10.0 + 1e-9
    k = known.increment.k
    s_known = np.sqrt(np.diag(known.increment.cov))[1::k]
    s_held = np.sqrt(np.diag(held.increment.cov))[1::k]
    ok = known.increment.estimable & held.increment.estimable
    assert np.all(s_held[ok] > s_known[ok]) and np.sqrt(np.mean((s_held[ok] / s_known[ok]) ** 2)) > 1.05, \
        (s_known, s_held)


def test_groups_placed_by_geometric_heights_do_not_move():
    """Mixed runs (ADS-B-placed or geometric plots beside pressure-only ones): a group without
    pressure-only plots keeps its height, finite, whatever its (empty) place says."""
    net = _network()
    # A rising QNH: at t = 0 (an empty place's time) it would be negative, the height NaN.
    net.height_model = HeightModel(**{**WEATHER, "qnh_rate_hpa_per_h": 0.6})
    place = np.array([[0.0, 1e5, 2e5, 1.7e9 + 3600.0], [1.0, 0.0, 0.0, 0.0]])
    shift = joint.height_shift_m(net, ["qnh_rate_hpa_per_h"], [0.5], np.array([30000.0, 0.0]),
                                 np.array([1.0, 0.0]), place)
    assert np.isfinite(shift).all() and shift[1] == 0.0 and abs(shift[0]) > 0.1
