"""The clock stage's joint along-track fit on accelerating aircraft (known offsets, seeded)."""
from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pytest

from pipeline.estimate import timing_fit
from pipeline.store import sqlfiles

FRAGMENT_S = 150.0
SPEED_MPS = 200.0
TRUE_S = {0: 0.4, 1: -0.2, 2: 0.05}          # radar time stamp minus true time


def _track_points(accel_mps2, n_frag=60, noise_m=20.0, seed=1):
    """Plots of three radars (4-6 s scans) on fragments of constant along-track acceleration.

    Radar 1 sees only the first half of each fragment (a coverage edge), so a
    line fitted to it is tangent to the motion at another time than radar 0's.
    """
    rng = np.random.default_rng(seed)
    cols = {"fid": [], "radar": [], "time_s": [], "along_m": []}
    for f in range(n_frag):
        a = accel_mps2                      # one sign: a bias does not average out
        for r, (period, t0, t1) in enumerate([(4.0, 0.0, 150.0), (5.0, 0.0, 75.0), (6.0, 30.0, 150.0)]):
            tau = np.arange(t0 + rng.uniform(0, period), t1, period)          # true times
            along = -15e3 + SPEED_MPS * tau + 0.5 * a * tau ** 2 + rng.normal(0, noise_m, tau.size)
            cols["fid"].append(np.full(tau.size, f))
            cols["radar"].append(np.full(tau.size, r))
            cols["time_s"].append(tau + TRUE_S[r])
            cols["along_m"].append(along)
    return {k: np.concatenate(v) for k, v in cols.items()}, noise_m


def _pair_offsets(accel_mps2, degree, gate_p=timing_fit.GROUP_GATE_P, **kw):
    pts, noise_m = _track_points(accel_mps2, **kw)
    con = duckdb.connect()
    con.register("track_points", pa.table(pts))
    mom = con.execute(sqlfiles.load("estimate/timing/group_moments"),
                      {"t_centre_s": FRAGMENT_S / 2, "min_plots": 5}).fetchnumpy()
    fo = timing_fit.fit(mom, np.full(len(mom["fid"]), noise_m ** 2), degree=degree, gate_p=gate_p)
    out = {}
    for a, b in [(0, 1), (0, 2), (1, 2)]:
        s = (fo.radar_a == a) & (fo.radar_b == b)
        w = 1.0 / fo.var_s2[s]
        out[(a, b)] = (np.sum(w * fo.offset_s[s]) / w.sum(), np.sqrt(1.0 / w.sum()),
                       fo.offset_s[s], np.sqrt(fo.var_s2[s]))
    return out


def test_accelerating_aircraft_give_unbiased_offsets_where_a_line_is_biased():
    quad = _pair_offsets(0.3, degree=2)
    # The straight-line model (the stage before), ungated: its misfit would gate every group.
    line = _pair_offsets(0.3, degree=1, gate_p=None)
    for (a, b), (mean, sigma, _, _) in quad.items():
        true = TRUE_S[a] - TRUE_S[b]
        assert abs(mean - true) < 3.5 * sigma and abs(mean - true) < 0.01
    # Constant-speed lines miss the curvature: radar 1's half-fragment line is off by ~alpha*t/v.
    mean, sigma, _, _ = line[(0, 1)]
    assert abs(mean - (TRUE_S[0] - TRUE_S[1])) > 0.03          # measured: 43 ms, against 4.5 +- 4.1 ms


def test_fragment_sigmas_are_honest_under_acceleration():
    quad = _pair_offsets(0.85, degree=2, n_frag=80, seed=4)
    z = np.concatenate([(o - (TRUE_S[a] - TRUE_S[b])) / s for (a, b), (_, _, o, s) in quad.items()])
    assert np.sqrt(np.mean(z ** 2)) == pytest.approx(1.0, abs=0.15)


def test_without_acceleration_both_degrees_agree_with_the_truth():
    for degree in (1, 2):
        for (a, b), (mean, sigma, _, _) in _pair_offsets(0.0, degree=degree, seed=2).items():
            assert abs(mean - (TRUE_S[a] - TRUE_S[b])) < 3.5 * sigma


def test_a_group_with_a_gross_along_track_outlier_is_gated():
    pts, noise_m = _track_points(0.3, n_frag=10, seed=3)
    hit = np.flatnonzero((pts["fid"] == 4) & (pts["radar"] == 2))[3]
    pts["along_m"][hit] += 2000.0
    con = duckdb.connect()
    con.register("track_points", pa.table(pts))
    mom = con.execute(sqlfiles.load("estimate/timing/group_moments"),
                      {"t_centre_s": FRAGMENT_S / 2, "min_plots": 5}).fetchnumpy()
    fo = timing_fit.fit(mom, np.full(len(mom["fid"]), noise_m ** 2))
    assert fo.n_groups_gated == 1
    assert not np.any((fo.fid == 4) & ((fo.radar_a == 2) | (fo.radar_b == 2)))
    assert np.sum(fo.fid == 4) == 1                       # radars 0 and 1 keep their pair


def test_gate_rounds_refit_only_the_fragments_they_change(monkeypatch):
    """Refitting only the fragments the gate changed gives the same bits as refitting all."""
    pts, noise_m = _track_points(0.3, n_frag=24, seed=5)
    # Gross outliers in two radars of several fragments: the gate needs more than one round.
    for fid, radar, size in [(3, 2, 2500.0), (7, 1, 1800.0), (7, 2, 900.0), (15, 0, 2200.0), (20, 2, 700.0)]:
        pts["along_m"][np.flatnonzero((pts["fid"] == fid) & (pts["radar"] == radar))[2]] += size
    con = duckdb.connect()
    con.register("track_points", pa.table(pts))
    mom = con.execute(sqlfiles.load("estimate/timing/group_moments"),
                      {"t_centre_s": FRAGMENT_S / 2, "min_plots": 5}).fetchnumpy()
    var = np.full(len(mom["fid"]), noise_m ** 2)
    fitted = []
    real_fit = timing_fit._fit_fragments
    monkeypatch.setattr(timing_fit, "_fit_fragments", lambda gr, *a: fitted.append(len(gr.rows)) or real_fit(gr, *a))
    reused = timing_fit.fit(mom, var)
    n_reused = sum(fitted)
    fitted.clear()
    real_refit = timing_fit._State.refit
    monkeypatch.setattr(timing_fit._State, "refit",
                        lambda self, frags, *a: real_refit(self, np.ones_like(frags), *a))
    fresh = timing_fit.fit(mom, var)
    assert reused.n_groups_gated == fresh.n_groups_gated >= 2
    for name in ("fid", "radar_a", "radar_b", "offset_s", "var_s2", "n_plots", "speed_mps"):
        assert np.array_equal(getattr(reused, name), getattr(fresh, name)), name
    # The fragments the gate left alone were not fitted again.
    assert n_reused < 0.7 * sum(fitted)
