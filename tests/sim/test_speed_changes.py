"""Ground-speed changes in the simulated traffic (ScenarioConfig.speed_change_fraction)."""
from __future__ import annotations

import numpy as np

from pipeline.sim import ScenarioConfig, simulate_scenario
from pipeline.sim.scenario import Scenario
from pipeline.sim.traffic import GEOD

SMALL = dict(n_radars=2, hours=0.15, n_aircraft_concurrent=40)


def test_speed_changes_vary_speed_within_the_fraction_and_stay_exact():
    fraction = 0.04
    varied = Scenario(ScenarioConfig(seed=5, speed_change_fraction=fraction, **SMALL)).traffic
    plain = Scenario(ScenarioConfig(seed=5, **SMALL)).traffic
    # The rest of the traffic is the same flights, starts and nominal speeds.
    assert np.array_equal(varied.aircraft_ids, plain.aircraft_ids)
    assert np.array_equal(varied.start_s, plain.start_s)
    assert np.array_equal(varied.speed_ms, plain.speed_ms)
    chunk = next(varied.chunks(600))
    valid = chunk.valid_interval()
    ratio = (chunk.piece_speed_ms / chunk.speed_ms[None, :])[valid]
    assert np.all(np.abs(ratio - 1.0) <= fraction + 1e-12)
    # Over minutes the speed changes by percents for most flights, smoothly (< 0.6 m/s per second).
    swing = np.array([np.ptp(chunk.piece_speed_ms[valid[:, j], j] / chunk.speed_ms[j])
                      for j in range(chunk.cols.size) if valid[:, j].sum() > 300])
    assert swing.size > 10 and np.median(swing) > 0.02
    accel = np.abs(np.diff(chunk.piece_speed_ms, axis=0))[valid[1:] & valid[:-1]]
    assert accel.max() < 0.6
    # Each 1-s piece is flown at its own speed: the vertex spacing is that speed exactly.
    j = int(np.argmax(valid.sum(axis=0)))
    k = np.flatnonzero(valid[:, j])
    d = GEOD.inv(chunk.lon_deg[k, j], chunk.lat_deg[k, j], chunk.lon_deg[k + 1, j], chunk.lat_deg[k + 1, j])[2]
    assert np.allclose(d, chunk.piece_speed_ms[k, j], atol=1e-6)
    assert not np.allclose(d, chunk.speed_ms[j], atol=1.0)


def test_speed_changes_off_by_default_keep_the_nominal_speed():
    chunk = next(Scenario(ScenarioConfig(seed=5, **SMALL)).traffic.chunks(600))
    assert np.array_equal(chunk.piece_speed_ms, np.broadcast_to(chunk.speed_ms, chunk.piece_speed_ms.shape))


def test_truth_records_the_speed_change_fraction():
    on = simulate_scenario(ScenarioConfig(seed=5, speed_change_fraction=0.04, **SMALL))
    off = simulate_scenario(ScenarioConfig(seed=5, **SMALL))
    assert on.truth["speed_change_fraction"] == 0.04 and off.truth["speed_change_fraction"] == 0.0
    # Same flights seen, at other places and times along their (re-timed) tracks.
    assert on.truth["n_aircraft"] == off.truth["n_aircraft"]
    assert not np.array_equal(on.plots.column("range_m").to_numpy()[:100],
                              off.plots.column("range_m").to_numpy()[:100])


def test_climb_accelerations_ramp_the_speed_in_climbs_and_descents_only():
    cfg = dict(seed=6, climb_acceleration_mps2=0.85, **SMALL)
    ramped = Scenario(ScenarioConfig(**cfg)).traffic
    plain = Scenario(ScenarioConfig(seed=6, **SMALL)).traffic
    assert np.array_equal(ramped.aircraft_ids, plain.aircraft_ids)
    assert np.array_equal(ramped.v_breaks, plain.v_breaks)
    chunk = next(ramped.chunks(600))
    valid = chunk.valid_interval()
    t = chunk.t0_s + np.arange(chunk.n_steps)
    heights = ramped.heights(chunk.cols, np.r_[t, t[-1] + 1])
    climb_rate = np.diff(heights, axis=0)                          # m per 1-s piece
    accel = np.diff(chunk.piece_speed_ms, axis=0)                  # m/s per s between pieces
    both = valid[1:] & valid[:-1]
    level = both & (np.abs(climb_rate[1:]) < 1e-9) & (np.abs(climb_rate[:-1]) < 1e-9)
    # Level flight: constant speed; climbs speed up, descents slow down, at 0.2-0.85 m/s^2.
    assert np.all(np.abs(accel[level]) < 1e-9)
    moving = both & (np.abs(accel) > 1e-9)
    assert moving.sum() > 200
    a = accel[moving]
    limited = (chunk.piece_speed_ms[1:][moving] <= 110.0 + 1e-9) | (chunk.piece_speed_ms[1:][moving] >= 300.0 - 1e-9)
    assert np.all(np.abs(a) <= 0.85 + 1e-9)
    # Steps of less than 0.2 m/s are a ramp's first or last (fractional) second, or a speed limit.
    assert np.mean((np.abs(a) >= 0.2 - 1e-9) | limited) > 0.9
    inside = (np.abs(climb_rate[1:]) > 0) & (np.abs(climb_rate[:-1]) > 0)   # not a segment's edge
    assert np.all(np.sign(accel[moving & inside]) == np.sign(climb_rate[1:][moving & inside]))
    # The position is still exact: vertex spacing is each piece's own speed.
    j = int(np.argmax(moving.sum(axis=0)))
    k = np.flatnonzero(valid[:, j])
    d = GEOD.inv(chunk.lon_deg[k, j], chunk.lat_deg[k, j], chunk.lon_deg[k + 1, j], chunk.lat_deg[k + 1, j])[2]
    assert np.allclose(d, chunk.piece_speed_ms[k, j], atol=1e-6)


def test_realistic_turns_climb_accelerations_on():
    assert ScenarioConfig(realistic=True, **SMALL).climb_acceleration_mps2 == 0.85
    assert ScenarioConfig(**SMALL).climb_acceleration_mps2 == 0.0
