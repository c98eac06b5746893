"""Alignment stage: SQL fragments, exact PCA heading and cross-track offsets, the gate."""
from __future__ import annotations

import dataclasses
import datetime as dt

import numpy as np
import pyarrow as pa
import pytest

from conftest import ingest_tables
from pipeline.estimate import align, align_plots
from pipeline import geodesy
from pipeline.store import db as store
from pipeline.estimate.model import Biases, Network
from pipeline.settings import RunSettings
from pipeline.store.sites import load_sites

C0 = (55.0, 37.0, 9000.0)          # scene centre: lat, lon, height
T0 = dt.datetime(2026, 1, 15, 10, 0, 10, tzinfo=dt.timezone.utc)   # 10 s into a 150-s window


def enu_to_geo(e, n, u, centre=C0):
    x, y, z = geodesy.enu_to_ecef(e, n, u, *centre)
    return geodesy.ecef_to_geodetic(x, y, z)


def scene(heading_deg, shifts_en, site_en, *, k=21, spacing_m=920.0, rotate_deg=0.0,
          az_bias_deg=None, noise=None, turn_rate_deg_s=0.0, seed=0):
    """Plots of one aircraft seen by several radars on one straight (or turning) track.

    Radar i sees the track shifted by ``shifts_en[i]`` (east, north metres in the
    frame at C0); sites are at ``site_en`` (east, north) at height 100 m.  The
    whole scene may be rotated about C0's vertical by ``rotate_deg`` (clockwise).
    """
    rng = np.random.default_rng(seed)
    rot = np.radians(rotate_deg)
    R = np.array([[np.cos(rot), np.sin(rot)], [-np.sin(rot), np.cos(rot)]])   # clockwise in (e, n)
    s = (np.arange(k) - (k - 1) / 2) * spacing_m
    if turn_rate_deg_s:
        # Circular arc at 230 m/s, heading changing by turn_rate each second.
        v = 230.0
        t = s / v
        hd = np.radians(heading_deg) + np.radians(turn_rate_deg_s) * t
        dt_ = np.diff(t, prepend=t[0])
        e_l = np.cumsum(v * dt_ * np.sin(hd))
        n_l = np.cumsum(v * dt_ * np.cos(hd))
        e_l -= e_l.mean()
        n_l -= n_l.mean()
    else:
        h = np.radians(heading_deg)
        e_l, n_l = s * np.sin(h), s * np.cos(h)
    sites, cols = [], {c: [] for c in ("radar_id", "aircraft_id", "time", "range_m", "azimuth_deg",
                                        "altitude_m", "lat_deg", "lon_deg")}
    for i, (shift, se) in enumerate(zip(shifts_en, site_en)):
        rid = f"R{i + 1}"
        se_r = R @ np.asarray(se, float)
        slat, slon, sh = enu_to_geo(se_r[0], se_r[1], 100.0 - C0[2] + 0.0 * se_r[0])
        # Put the site at 100 m above the ellipsoid exactly.
        sh = 100.0
        sites.append((rid, float(slat), float(slon), sh))
        pe = np.stack([e_l + shift[0], n_l + shift[1]])
        pe = R @ pe
        lat, lon, hh = enu_to_geo(pe[0], pe[1], np.zeros(k))
        r_m, az, _ = geodesy.geodetic_to_polar(slat, slon, sh, lat, lon, hh)
        if az_bias_deg is not None:
            az = np.mod(az + az_bias_deg[i], 360.0)
        if noise is not None:
            r_m = r_m + rng.normal(0, noise[0], k)
            az = np.mod(az + rng.normal(0, noise[1], k), 360.0)
        if az_bias_deg is not None or noise is not None:
            lat, lon, hh = geodesy.polar_to_geodetic(slat, slon, sh, r_m, az, hh)
        times = [T0 + dt.timedelta(seconds=4.0 * j + 0.37 * i) for j in range(k)]
        cols["radar_id"] += [rid] * k
        cols["aircraft_id"] += ["ABC123"] * k
        cols["time"] += times
        cols["range_m"] += list(r_m)
        cols["azimuth_deg"] += list(az)
        cols["altitude_m"] += list(hh)
        cols["lat_deg"] += list(lat)
        cols["lon_deg"] += list(lon)
    plots = pa.table({**cols, "time": pa.array(cols["time"], pa.timestamp("us", tz="UTC"))})
    site_t = pa.table({"radar_id": [s[0] for s in sites], "lat_deg": [s[1] for s in sites],
                       "lon_deg": [s[2] for s in sites], "height_m": [s[3] for s in sites]})
    return plots, site_t


def run_align(tmp_path, plots, sites, settings=None, name="a"):
    db = tmp_path / f"{name}.duckdb"
    ingest_tables(db, plots, sites, tmp_path / name)
    settings = settings or RunSettings()
    con = store.connect(db)
    try:
        net = Network(load_sites(con))
        align.form_groups(con, settings)
        return align.align(con, net, Biases.zeros(len(net)), settings), net
    finally:
        con.close()


SITES3 = [(-150e3, -60e3), (120e3, -90e3), (30e3, 170e3)]
SHIFTS3 = [(300.0, -120.0), (-500.0, 40.0), (200.0, 80.0)]      # sum zero: mean point stays at C0


def expected_d(shifts, heading_deg, rotate_deg=0.0):
    h = np.radians(heading_deg + rotate_deg)
    n = np.array([-np.cos(h), np.sin(h)])           # (east, north) of (sin A, -cos A) in (north, east)
    rot = np.radians(rotate_deg)
    R = np.array([[np.cos(rot), np.sin(rot)], [-np.sin(rot), np.cos(rot)]])
    y = [float((R @ np.asarray(s)) @ n) for s in shifts]
    return {(i, j): y[i] - y[j] for i in range(len(y)) for j in range(len(y)) if i < j}


def pair_d(al):
    fid, ga, gb = align.pairs(al)
    return {(int(al.g_radar[a]), int(al.g_radar[b])): al.g_y[a] - al.g_y[b] for a, b in zip(ga, gb)}


@pytest.mark.parametrize("heading", [0.0, 90.0, 30.0, 135.0, 0.001, 179.999, 60.0])
def test_heading_and_offsets_exact(tmp_path, heading):
    plots, sites = scene(heading, SHIFTS3, SITES3)
    al, _ = run_align(tmp_path, plots, sites)
    assert al.n_fragments == 1 and al.f_used[0]
    # Heading of a line, in [0, 180): compare modulo 180 on the circle.
    diff = (al.f_heading_deg[0] - heading + 90.0) % 180.0 - 90.0
    assert abs(np.radians(diff)) <= 1e-9
    # D's sign follows the reported heading (a line at 0 deg is also one at 180 deg,
    # with the opposite normal), so the expectation uses the heading reported.
    got, want = pair_d(al), expected_d(SHIFTS3, float(al.f_heading_deg[0]))
    assert set(got) == set(want)
    for key in want:
        assert abs(got[key] - want[key]) <= 1e-6, (key, got[key], want[key])
    # The mean point of the plots is the scene centre, so the frame is known exactly.
    x0 = np.array(geodesy.geodetic_to_ecef(*C0))
    xc = np.array(geodesy.geodetic_to_ecef(*al.f_centre[0]))
    assert np.linalg.norm(xc - x0) < 1e-6


def test_azimuths_across_north(tmp_path):
    # A radar due south of the track: its plots' azimuths straddle 0/360.
    sites = [(0.0, -120e3), (100e3, 40e3)]
    shifts = [(40.0, 250.0), (-40.0, -250.0)]
    plots, site_t = scene(90.0, shifts, sites, k=31)
    az = np.array(plots.column("azimuth_deg").to_pylist())[:31]
    assert az.max() > 350 and az.min() < 10
    al, _ = run_align(tmp_path, plots, site_t)
    assert abs(al.f_heading_deg[0] - 90.0) < 1e-7
    got = pair_d(al)[(0, 1)]
    assert abs(got - expected_d(shifts, 90.0)[(0, 1)]) <= 1e-6


def test_reordering_invariance(tmp_path):
    plots, sites = scene(47.0, SHIFTS3, SITES3)
    al1, _ = run_align(tmp_path, plots, sites, name="ordered")
    perm = np.random.default_rng(3).permutation(plots.num_rows)
    al2, _ = run_align(tmp_path, plots.take(pa.array(perm)), sites, name="shuffled")
    assert abs(al1.f_heading_deg[0] - al2.f_heading_deg[0]) < 1e-10
    d1, d2 = pair_d(al1), pair_d(al2)
    for key in d1:
        assert abs(d1[key] - d2[key]) < 1e-7


@pytest.mark.parametrize("angle", [25.0, 110.0, 200.0])
def test_rotation_invariance(tmp_path, angle):
    heading = 20.0
    plots, sites = scene(heading, SHIFTS3, SITES3)
    plots_r, sites_r = scene(heading, SHIFTS3, SITES3, rotate_deg=angle)
    al, _ = run_align(tmp_path, plots, sites, name="base")
    al_r, _ = run_align(tmp_path, plots_r, sites_r, name="rot")
    diff = (al_r.f_heading_deg[0] - (heading + angle) + 90.0) % 180.0 - 90.0
    assert abs(diff) < 1e-7
    d, d_r = pair_d(al), pair_d(al_r)
    # Cross-track offsets are unchanged up to the sign the line's orientation picks.
    for key in d:
        assert abs(abs(d_r[key]) - abs(d[key])) < 1e-6
        assert abs(d[key]) > 1.0


def test_paper_formula_as_printed_is_wrong(tmp_path):
    """The paper prints A = 0.5*arctg((s11-s22)/(2 s12)); on a 30-deg line it gives 15 deg."""
    plots, sites = scene(30.0, SHIFTS3, SITES3)
    al, _ = run_align(tmp_path, plots, sites)
    assert abs(al.f_heading_deg[0] - 30.0) < 1e-7
    cov = al.g_cov[al.g_used]
    w = al.g_n[al.g_used][:, None, None]
    s = (cov * w).sum(0) / w.sum()
    s_ee, s_ne, s_nn = s[0, 0], s[0, 1], s[1, 1]
    paper = np.degrees(0.5 * np.arctan((s_nn - s_ee) / (2 * s_ne)))
    assert abs(paper - 15.0) < 1e-6            # = 45 deg - A, not A
    ours = np.degrees(0.5 * np.arctan2(2 * s_ne, s_nn - s_ee))
    assert abs(ours - 30.0) < 1e-6


def test_gate_rejects_turn_keeps_straight_biased(tmp_path):
    settings = RunSettings(nominal_range_noise_m=50.0, nominal_azimuth_noise_deg=0.08)
    noise = (50.0, 0.08)
    # A 1 deg/s turn over 80 s: both radars' own lines fail.
    plots, sites = scene(40.0, [(0, 0), (0, 0)], SITES3[:2], noise=noise, turn_rate_deg_s=1.0, seed=5)
    al, _ = run_align(tmp_path, plots, sites, settings, name="turn")
    assert not al.f_used[0]
    assert al.f_reason[0].startswith("not straight")
    assert set(al.g_reason) == {"not straight"}
    # A straight track seen by a radar biased 5 deg in azimuth (uncorrected): its
    # own track is rotated, not bent, so it passes the per-radar gate.
    plots, sites = scene(40.0, [(0, 0), (0, 0)], SITES3[:2], noise=noise, az_bias_deg=[5.0, 0.0], seed=6)
    al, _ = run_align(tmp_path, plots, sites, settings, name="biased")
    assert al.f_used[0] and al.g_used.all()
    # The 5 deg bias shifts radar 1's track by kilometres: the offset sees it.
    assert abs(pair_d(al)[(0, 1)]) > 1000.0



def test_each_cause_has_its_own_reason(tmp_path):
    """Fragments lost to a turn, to a radar not estimable and to plots lost in correction say so."""
    settings = RunSettings(nominal_range_noise_m=50.0, nominal_azimuth_noise_deg=0.08)
    sites4 = SITES3 + [(-90e3, 140e3)]
    zero = [(0, 0)] * 4

    def seen_by(plots, aircraft, radars):
        keep = np.isin(np.array(plots.column("radar_id").to_pylist()), radars)
        part = plots.filter(pa.array(keep))
        return part.set_column(part.schema.get_field_index("aircraft_id"), "aircraft_id",
                               pa.array([aircraft] * part.num_rows))
    straight, sites = scene(40.0, zero, sites4, noise=(50.0, 0.08), seed=6)
    turning, _ = scene(40.0, zero, sites4, noise=(50.0, 0.08), turn_rate_deg_s=1.0, seed=5)
    plots = pa.concat_tables([seen_by(turning, "TURN01", ["R1", "R2"]),     # 1 deg/s turn
                              seen_by(straight, "EXCL01", ["R1", "R3"]),    # R3: not estimable
                              seen_by(straight, "LOST01", ["R1", "R4"]),    # R4: plots lost in correction
                              seen_by(straight, "GOOD01", ["R1", "R2"])])
    db = tmp_path / "causes.duckdb"
    ingest_tables(db, plots, sites, tmp_path / "in")
    con = store.connect(db)
    try:
        net = Network(load_sites(con))
        r3, r4 = net.radar_ids.index("R3"), net.radar_ids.index("R4")
        biases = Biases.zeros(len(net))
        # A range gain of 99 puts R4's corrected plots at ~2 km: below the aircraft, no elevation reaches them.
        biases.range_gain[r4] = 99.0
        excluded = np.zeros(len(net), dtype=bool)
        excluded[r3] = True
        align.form_groups(con, settings)
        al = align.align(con, net, biases, settings, excluded_radars=excluded)
        # Groups formed for two radars, aligned asking for three: nothing else is wrong with GOOD01.
        strict = dataclasses.replace(settings, min_radars=3)
        al3 = align.align(con, net, biases, strict, excluded_radars=excluded)
    finally:
        con.close()

    def reasons(a):
        ids = np.array(net.radar_ids)
        frag = {a.f_aircraft[f]: a.f_reason[f] for f in range(a.n_fragments)}
        group = {(a.f_aircraft[a.g_fid[g]], ids[a.g_radar[g]]): a.g_reason[g] for g in range(a.n_groups)}
        return frag, group
    frag, group = reasons(al)
    assert frag == {"TURN01": "not straight (turn or manoeuvre)", "EXCL01": "radar not estimable",
                    "LOST01": "too few plots after correction", "GOOD01": None}
    assert group == {("TURN01", "R1"): "not straight", ("TURN01", "R2"): "not straight",
                     ("EXCL01", "R1"): "fragment not used", ("EXCL01", "R3"): "radar not estimable",
                     ("LOST01", "R1"): "fragment not used", ("LOST01", "R4"): "too few plots after correction",
                     ("GOOD01", "R1"): None, ("GOOD01", "R2"): None}
    assert dict(zip(al.f_aircraft, al.f_n_used)) == {"TURN01": 0, "EXCL01": 1, "LOST01": 1, "GOOD01": 2}
    lost = [g for g in range(al.n_groups) if (al.f_aircraft[al.g_fid[g]], al.g_radar[g]) == ("LOST01", r4)]
    assert al.g_n[lost].tolist() == [0]
    # A fragment left with one usable radar has that radar's line (the track is at 40 deg), not 0 deg.
    # One radar's line: ~210 m across-track noise at 150 km over 21 plots on 18 km, sigma ~0.5 deg.
    heading = dict(zip(al.f_aircraft, al.f_heading_deg))
    for aircraft in ("EXCL01", "LOST01", "GOOD01"):
        assert abs(heading[aircraft] - 40.0) < 2.0, (aircraft, heading[aircraft])
    frag3, group3 = reasons(al3)
    assert frag3 == {**frag, "GOOD01": "too few radars"}
    assert group3 == {**group, ("GOOD01", "R1"): "fragment not used", ("GOOD01", "R2"): "fragment not used"}


def test_sql_fragments_hand_checked(tmp_path):
    """Fragment windows and plot-count rules against a hand-made table."""
    base = dt.datetime(2026, 1, 15, 10, 0, 0, tzinfo=dt.timezone.utc)   # a window boundary (150 s grid)
    rows = []

    def add(aircraft, radar, window, count):
        for j in range(count):
            rows.append((radar, aircraft, base + dt.timedelta(seconds=150 * window + 2 + 5 * j)))
    add("AAAAAA", "R1", 0, 10)
    add("AAAAAA", "R2", 0, 8)
    add("AAAAAA", "R3", 0, 7)     # below 8 plots: not counted
    add("BBBBBB", "R1", 0, 9)     # a single radar: no fragment
    add("AAAAAA", "R1", 1, 8)
    add("AAAAAA", "R3", 1, 12)
    plots = pa.table({
        "radar_id": [r[0] for r in rows], "aircraft_id": [r[1] for r in rows],
        "time": pa.array([r[2] for r in rows], pa.timestamp("us", tz="UTC")),
        "range_m": [150e3 + 200.0 * i for i in range(len(rows))], "azimuth_deg": [45.0] * len(rows),
        "altitude_m": [9000.0] * len(rows)})
    sites = pa.table({"radar_id": ["R1", "R2", "R3"], "lat_deg": [55.0, 56.0, 55.5],
                      "lon_deg": [37.0, 38.0, 36.0], "height_m": [100.0, 100.0, 100.0]})
    db = tmp_path / "f.duckdb"
    ingest_tables(db, plots, sites, tmp_path / "in")
    con = store.connect(db)
    try:
        align.form_groups(con, RunSettings())
        got = con.sql("SELECT gid, fid, aircraft_id, win - min(win) OVER () AS w, radar_id, n_plots "
                      "FROM frag_groups ORDER BY gid").fetchall()
    finally:
        con.close()
    assert got == [
        (0, 0, "AAAAAA", 0, "R1", 10),
        (1, 0, "AAAAAA", 0, "R2", 8),
        (2, 1, "AAAAAA", 1, "R1", 8),
        (3, 1, "AAAAAA", 1, "R3", 12),
    ]


def test_time_slice_cuts_the_same_fragments(tmp_path):
    """A slice of the plots aligns its fragments exactly as the whole does (fixed UTC grid)."""
    from pipeline import sim as simulate
    case = simulate.simulate_scenario(simulate.ScenarioConfig(seed=8, n_radars=5, hours=0.5,
                                                              n_aircraft_concurrent=60))
    db = tmp_path / "s.duckdb"
    ingest_tables(db, case.plots, case.sites, tmp_path / "in")
    start = case.config.start_time.astimezone(dt.timezone.utc).replace(tzinfo=None)
    grid = dt.datetime(start.year, start.month, start.day)          # 150 s divides a day
    t_from, t_to = grid + dt.timedelta(seconds=150 * 4), grid + dt.timedelta(seconds=150 * 8)
    con = store.connect(db)
    try:
        net = Network(load_sites(con))
        whole_s = RunSettings()
        align.form_groups(con, whole_s)
        whole = align.align(con, net, Biases.zeros(len(net)), whole_s)
        part_s = RunSettings(time_from=t_from, time_to=t_to)
        align.form_groups(con, part_s)
        part = align.align(con, net, Biases.zeros(len(net)), part_s, noise_model=whole.noise_model)
    finally:
        con.close()

    def by_key(al):
        return {(al.f_aircraft[f], al.f_t_min[f]): f for f in range(al.n_fragments)}
    kw, kp = by_key(whole), by_key(part)
    assert len(kp) > 50 and set(kp) <= set(kw)
    for key, fp in kp.items():
        fw = kw[key]
        assert part.f_used[fp] == whole.f_used[fw]
        if part.f_used[fp]:
            assert abs(part.f_heading_deg[fp] - whole.f_heading_deg[fw]) < 1e-9
            yp = {int(part.g_radar[g]): part.g_y[g] for g in np.flatnonzero(part.g_fid == fp)}
            yw = {int(whole.g_radar[g]): whole.g_y[g] for g in np.flatnonzero(whole.g_fid == fw)}
            assert yp.keys() == yw.keys()
            for r in yp:
                assert abs(yp[r] - yw[r]) < 1e-6


def test_plots_kept_in_memory_align_as_streamed(tmp_path):
    """A pass over the plots kept in memory gives the streamed pass's groups (within rounding)."""
    plots, sites = scene(35.0, SHIFTS3, SITES3, noise=(40.0, 0.05), k=41, seed=3)
    db = tmp_path / "c.duckdb"
    ingest_tables(db, plots, sites, tmp_path / "c")
    con = store.connect(db)
    try:
        net = Network(load_sites(con))
        biases = Biases(np.array([0.2, -0.1, 0.05]), np.array([30.0, -20.0, 5.0]), np.zeros(3))
        settings = RunSettings()
        align.form_groups(con, settings)
        streamed = align.align(con, net, biases, settings)
        cached = align_plots._CACHE.get(con)
        kept = align.align(con, net, biases, settings)
        # Ordered by radar, then group: each block one radar's, its groups contiguous runs.
        assert np.all(np.diff(streamed.g_radar[cached.gid]) >= 0)
        for k in range(3):
            assert np.all(np.diff(cached.gid[cached.radar_start[k]:cached.radar_start[k + 1]]) >= 0)
            assert np.all(streamed.g_radar[cached.gid[cached.radar_start[k]:cached.radar_start[k + 1]]] == k)
        blocks = list(cached.blocks(align_plots.BLOCK_ROWS))
        assert all(np.ndim(b[1]) == 0 for b in blocks) and sum(len(b[0]) for b in blocks) == len(cached.gid)
        assert len(cached.gid) == streamed.g_n.sum() > 0.8 * plots.num_rows
        # Forming the groups again drops them; with no memory for them none are kept.
        none = RunSettings(plot_cache_mb=0)
        align.form_groups(con, none)
        assert align_plots._CACHE.get(con) is None
        align.align(con, net, biases, none)
        assert align_plots._CACHE.get(con) is None
    finally:
        con.close()
    np.testing.assert_array_equal(kept.g_n, streamed.g_n)
    np.testing.assert_allclose(kept.g_ecef, streamed.g_ecef, rtol=0, atol=1e-6)
    np.testing.assert_allclose(kept.g_y, streamed.g_y, rtol=0, atol=1e-6)
    np.testing.assert_allclose(kept.g_own_var, streamed.g_own_var, rtol=1e-9, atol=1e-6)
    assert np.ptp(streamed.g_y) > 100.0          # the offsets compared are not trivially zero


def test_plot_cache_mb_is_validated():
    from pipeline.errors import InputError
    RunSettings(plot_cache_mb=0).validate()
    with pytest.raises(InputError, match="plot_cache_mb"):
        RunSettings(plot_cache_mb=-1).validate()


def test_arrow_columns_become_the_same_numpy_values_without_to_numpy():
    """Primitive columns are viewed in place (offsets of sliced batches honoured); others go to to_numpy."""
    rng = np.random.default_rng(2)
    batch = pa.record_batch([pa.array(rng.integers(0, 9, 50).astype(np.int32)),
                             pa.array(rng.integers(0, 9, 50)), pa.array(rng.normal(size=50)),
                             pa.array([1.5, None] * 25)], names=["i32", "i64", "f64", "nulls"])
    for part in (batch, batch.slice(7, 30)):
        for i in range(3):
            col = part.column(i)
            got = align_plots._numpy_of(col)
            assert got.dtype == col.to_numpy().dtype and len(got) == len(col)
            np.testing.assert_array_equal(got, col.to_numpy())
        with pytest.raises(pa.ArrowInvalid):         # as to_numpy: the plots have no NULLs
            align_plots._numpy_of(part.column(3))


def test_kept_plots_are_sorted_stably_by_radar_then_group():
    """_sorted_cache: radar-major, then gid, each group's plots in stream order (a stable sort)."""
    rng = np.random.default_rng(8)
    g_radar = rng.integers(0, 5, 300).astype(np.int32)
    parts = []
    for lo in range(0, 5000, 1200):
        n = min(1200, 5000 - lo)
        t = np.arange(lo, lo + n, dtype=float)           # the stream order, as a column
        parts.append((rng.integers(0, 300, n).astype(np.int32), t + 0.25, t + 0.5, t + 0.75, t))
    gid_all = np.concatenate([p[0] for p in parts])
    order = np.lexsort((np.arange(len(gid_all)), gid_all, g_radar[gid_all]))
    kept = align_plots._sorted_cache({}, parts, g_radar)
    np.testing.assert_array_equal(kept.gid, gid_all[order])
    np.testing.assert_array_equal(kept.time_s, order.astype(float))
    np.testing.assert_array_equal(kept.range_m, order + 0.25)
    np.testing.assert_array_equal(kept.radar_start, np.r_[0, np.cumsum(np.bincount(g_radar[gid_all], minlength=5))])


def _old_kept_order(gid: np.ndarray, g_radar: np.ndarray) -> np.ndarray:
    """The kept plots' order as _sorted_cache made it before its gathers went by gid range (kept as the reference)."""
    by_radar = np.argsort(g_radar, kind="stable")
    rank = np.empty(len(g_radar), np.int64)
    rank[by_radar] = np.arange(len(g_radar))
    order = rank[gid]
    order <<= 32
    order |= np.arange(len(gid), dtype=np.int64)
    order.sort()
    return order & 0xFFFFFFFF


@pytest.mark.parametrize("batch_rows", [150, 7, 10 ** 6])
def test_kept_plots_scattered_from_the_batches_keep_the_old_order(batch_rows):
    """Scattered from the batches (one, a few, many), the kept columns are the old single sort's, bit for bit.

    A stream like the store's: windows in time order, each window's groups
    numbered (fid, radar) and their plots interleaved at random; some radars
    have no groups in a window, and one column comes as float32 (cast).
    """
    rng = np.random.default_rng(21)
    g_radar, gids = [], []
    for _window in range(40):
        radars = [r for r in range(7) if rng.random() < 0.7]
        first = len(g_radar)
        g_radar += [int(r) for _ in range(rng.integers(1, 4)) for r in radars]
        gids.append(rng.integers(first, len(g_radar), rng.integers(5, 60)))
    g_radar = np.array(g_radar, np.int32)
    gid = np.concatenate(gids).astype(np.int32)
    cols = [rng.normal(size=len(gid)) * 1e5 for _ in range(3)] + [rng.normal(size=len(gid)).astype(np.float32)]
    parts = [(gid[lo:lo + batch_rows], *(c[lo:lo + batch_rows] for c in cols))
             for lo in range(0, len(gid), batch_rows)]
    order = _old_kept_order(gid, g_radar)
    np.testing.assert_array_equal(order, np.lexsort((np.arange(len(gid)), gid, g_radar[gid])))
    kept = align_plots._sorted_cache({}, parts, g_radar)
    assert parts == []
    assert kept.gid.dtype == np.int32 and len(kept.gid) == len(gid)
    np.testing.assert_array_equal(kept.gid, gid[order])
    for got, col in zip((kept.range_m, kept.azimuth_deg, kept.height_m, kept.time_s), cols):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, col.astype(np.float64)[order])
    np.testing.assert_array_equal(kept.radar_start, np.r_[0, np.cumsum(np.bincount(g_radar[gid], minlength=7))])


def test_kept_plots_of_an_empty_stream():
    """No batches (groups without plots, or none at all): empty sorted columns, every radar start at 0."""
    for g_radar in (np.array([0, 2, 1], np.int32), np.zeros(0, np.int32)):
        kept = align_plots._sorted_cache({}, [], g_radar)
        assert kept.gid.dtype == np.int32 and len(kept.gid) == 0
        for col in (kept.range_m, kept.azimuth_deg, kept.height_m, kept.time_s):
            assert col.dtype == np.float64 and len(col) == 0
        np.testing.assert_array_equal(kept.radar_start, np.zeros(len(np.unique(g_radar)) + 1 if len(g_radar) else 1))
