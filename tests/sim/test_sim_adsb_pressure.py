"""Simulated ADS-B pressure altitude (I021/145): the altimeter through the scenario's atmosphere."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from pipeline import sim
from pipeline.sim.adsb import PRESSURE_QUANTUM_FT, adsb_reports

FT_M = 0.3048
START = dt.datetime(2026, 1, 15, 6, tzinfo=dt.timezone.utc)
CFG = dict(seed=4, n_radars=2, hours=0.1, n_aircraft_concurrent=40, truth_columns=True, start_time=START)


def _columns(a):
    t_s = a.column("time").cast("int64").to_numpy() / 1e6 - START.timestamp()
    return (t_s, *(a.column(k).to_numpy() for k in ("true_lat_deg", "true_lon_deg", "true_height_m",
                                                     "pressure_altitude_ft")))


def test_pressure_altitude_is_the_atmosphere_inverse_on_a_non_standard_day():
    s = sim.Scenario(sim.ScenarioConfig(realistic=True, **CFG))
    assert not s.height_model.is_uniform()           # gradients and rates: position and time matter
    t_s, lat, lon, h, ft = _columns(adsb_reports(s, 1.0))
    assert len(ft) > 2000
    assert np.all(np.mod(ft, PRESSURE_QUANTUM_FT) == 0)
    want = s.height_model.pressure_altitude_ft(h, lat, lon, t_s)
    assert np.max(np.abs(ft - want)) <= PRESSURE_QUANTUM_FT / 2 + 1e-6
    # and back: the height model places the report within a quantum of its true height
    assert np.max(np.abs(s.height_model.height_m(ft, lat, lon, t_s) - h)) < PRESSURE_QUANTUM_FT * FT_M
    # a warm, high-pressure day: the altimeter reads well below the true height in feet
    below = h / FT_M - ft
    assert np.median(below) > 300.0 and np.all(below > 200.0)
    assert np.corrcoef(below, h)[0, 1] > 0.9          # more so the higher (dT acts on the column)


def test_without_pressure_altitude_it_is_the_true_height_in_feet():
    s = sim.Scenario(sim.ScenarioConfig(**CFG))
    _, _, _, h, ft = _columns(adsb_reports(s, 0.5))
    assert np.array_equal(ft, np.round(h / FT_M / PRESSURE_QUANTUM_FT) * PRESSURE_QUANTUM_FT)
    assert np.max(np.abs(ft - h / FT_M)) == pytest.approx(PRESSURE_QUANTUM_FT / 2, abs=0.5)
