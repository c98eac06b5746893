"""frag_groups' pressure figures (one aggregate pass, sql/estimate/align/groups.sql) against the
join of every plot with frag_groups that sql/estimate/joint/group_pressure.sql used to be, on a
small seeded realistic world (pressure-only plots), with some plots made geometric and some
made special targets."""
from __future__ import annotations

import shutil

import duckdb
import numpy as np
import pytest

from conftest import simulated_store
from pipeline.estimate import align as align_mod
from pipeline.estimate import joint
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles

# The reference: the former group_pressure.sql, a second full join of the plots with frag_groups
# (the same join as estimate/align/plots.sql, so it describes the plots the alignment uses).
OLD_JOIN = """
SELECT g.gid, any_value(g.radar_id) AS radar_id,
       count(*) AS n_plots,
       avg(CASE WHEN p.altitude_m IS NULL AND p.pressure_altitude_ft IS NOT NULL THEN 1.0 ELSE 0.0 END)
           AS pressure_share,
       avg(CASE WHEN p.altitude_m IS NULL THEN CAST(p.pressure_altitude_ft AS DOUBLE) END) AS pressure_ft,
       avg(CASE WHEN p.altitude_m IS NULL THEN p.range_m * sin(radians(p.azimuth_deg)) END) AS pressure_x_m,
       avg(CASE WHEN p.altitude_m IS NULL THEN p.range_m * cos(radians(p.azimuth_deg)) END) AS pressure_y_m,
       avg(CASE WHEN p.altitude_m IS NULL THEN epoch_us(p.time) * 1e-6 END) AS pressure_time_s
FROM frag_groups g
LEFT JOIN plots p
  ON g.aircraft_id = p.aircraft_id
 AND g.radar_id = p.radar_id
 AND g.win = CAST(floor(epoch_us(p.time) / $fragment_us) AS BIGINT)
 AND p.associable AND p.time >= $t_from AND p.time < $t_to
GROUP BY g.gid
ORDER BY g.gid
"""
# The reference for frag_groups itself: estimate/align/groups.sql before its lean branch and one window.
OLD_GROUPS = """
CREATE OR REPLACE TEMP TABLE frag_groups_before AS
WITH g AS (
    SELECT aircraft_id,
           CAST(floor(epoch_us(time) / $fragment_us) AS BIGINT) AS win,
           radar_id,
           count(*)         AS n_plots,
           min(time)        AS t_min,
           max(time)        AS t_max,
           count(*) FILTER (WHERE $pressure AND altitude_m IS NULL AND pressure_altitude_ft IS NOT NULL)
                            AS n_pressure,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN CAST(pressure_altitude_ft AS DOUBLE) END)
                            AS pressure_ft,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN range_m * sin(radians(azimuth_deg)) END)
                            AS pressure_x_m,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN range_m * cos(radians(azimuth_deg)) END)
                            AS pressure_y_m,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN epoch_us(time) * 1e-6 END)
                            AS pressure_time_s
    FROM plots
    WHERE associable AND time >= $t_from AND time < $t_to
    GROUP BY aircraft_id, win, radar_id
    HAVING count(*) - count(*) FILTER (WHERE $special AND report_type IS NOT NULL
               AND (contains(report_type, '[test]') OR contains(report_type, '[simulated]')
                    OR contains(report_type, '[field monitor]')))
           >= $min_plots
),
f AS (
    SELECT aircraft_id, win
    FROM g
    GROUP BY ALL
    HAVING count(*) >= $min_radars
)
SELECT CAST(row_number() OVER (ORDER BY g.win, g.aircraft_id, g.radar_id) - 1 AS INTEGER) AS gid,
       CAST(dense_rank() OVER (ORDER BY g.win, g.aircraft_id) - 1 AS INTEGER)             AS fid,
       g.aircraft_id, g.win, g.radar_id, g.n_plots, g.t_min, g.t_max,
       g.n_pressure / g.n_plots AS pressure_share,
       g.pressure_ft, g.pressure_x_m, g.pressure_y_m, g.pressure_time_s
FROM g SEMI JOIN f ON f.aircraft_id = g.aircraft_id AND f.win = g.win;
"""
COLUMNS = ("pressure_share", "pressure_ft", "pressure_x_m", "pressure_y_m", "pressure_time_s")
SIM = {"seed": 4, "n_radars": 6, "hours": 0.25, "realistic": True}


@pytest.fixture(scope="module")
def pressure_store(tmp_path_factory):
    return simulated_store(tmp_path_factory.mktemp("pressure"), SIM)


def _groups(db, settings):
    con = duckdb.connect(str(db), read_only=True)
    try:
        align_mod.form_groups(con, settings)
        new = joint.group_pressure(con)
        old = con.execute(OLD_JOIN, align_mod.window_params(settings)).fetchnumpy()
        keys = con.execute("SELECT aircraft_id, win, radar_id FROM frag_groups ORDER BY gid").fetchall()
        _assert_shares_are_the_figures(con, new)
        _assert_groups_are_the_old_sql_s(con, settings)
    finally:
        con.close()
    return new, old, keys


def _assert_groups_are_the_old_sql_s(con, settings):
    """frag_groups (every column, every row, the gid and fid numbering) as the previous groups.sql made it."""
    pressure, special = con.execute(sqlfiles.load("estimate/align/slice_kinds"), align_mod.window(settings)).fetchall()[0]
    con.execute(OLD_GROUPS, {**align_mod.window_params(settings), "min_plots": settings.min_plots_per_radar,
                             "min_radars": settings.min_radars, "pressure": pressure, "special": special})
    assert con.execute("DESCRIBE frag_groups").fetchall() == con.execute("DESCRIBE frag_groups_before").fetchall()
    new = con.execute("SELECT * FROM frag_groups ORDER BY gid").fetchnumpy()
    old = con.execute("SELECT * FROM frag_groups_before ORDER BY gid").fetchnumpy()
    assert len(new["gid"]) > 200 and np.array_equal(new["gid"], np.arange(len(new["gid"])))
    for name in ("gid", "fid", "aircraft_id", "win", "radar_id", "n_plots", "t_min", "t_max"):
        assert np.array_equal(new[name], old[name]), name
    for name in COLUMNS:       # averages: the same plots, summed in any order
        a, b = _floats(new[name]), _floats(old[name])
        assert np.array_equal(np.isnan(a), np.isnan(b)), name
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=1e-12, err_msg=name)


def _assert_shares_are_the_figures(con, figures):
    """What joint.setup reads of every group (estimate/joint/group_shares.sql) is group_pressure's."""
    shares = con.execute(sqlfiles.load("estimate/joint/group_shares")).fetchnumpy()
    assert np.array_equal(shares["n_plots"], figures["n_plots"])
    assert np.array_equal(shares["pressure_share"], _floats(figures["pressure_share"]))
    assert not np.ma.is_masked(shares["pressure_ft"])
    assert np.array_equal(shares["pressure_ft"], np.nan_to_num(_floats(figures["pressure_ft"])))


def _floats(column) -> np.ndarray:
    """A fetched column as floats, NULL (masked) as NaN."""
    return np.ma.filled(np.ma.asarray(column, dtype=float), np.nan)


def _assert_same(new, old):
    assert np.array_equal(new["gid"], old["gid"]) and list(new["radar_id"]) == list(old["radar_id"])
    assert np.array_equal(new["n_plots"], old["n_plots"])
    for c in COLUMNS:
        a, b = _floats(new[c]), _floats(old[c])
        assert np.array_equal(np.isnan(a), np.isnan(b)), c
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=1e-12, atol=1e-9, err_msg=c)


def test_pressure_figures_of_the_pass_equal_the_join(pressure_store, tmp_path):
    """Mixed groups (some plots geometric) and special-target plots inside groups: the columns
    read from frag_groups equal the join's, the special plots counted as the alignment's join does."""
    db = tmp_path / "mixed.duckdb"
    shutil.copy(pressure_store, db)
    con = duckdb.connect(str(db))
    try:
        # Every third plot placed by a geometric height; a few plots of each aircraft turned into
        # test targets (same address: inside the groups the alignment joins them to).
        con.execute("UPDATE plots SET altitude_m = 10000.0 WHERE hash(time, radar_id) % 3 = 0")
        con.execute("UPDATE plots SET report_type = 'modes roll-call [test]' WHERE hash(time, radar_id) % 17 = 0")
        n_special = con.execute("SELECT count(*) FROM plots WHERE report_type IS NOT NULL").fetchall()[0][0]
    finally:
        con.close()
    assert n_special > 100
    new, old, _ = _groups(db, RunSettings())
    assert len(new["gid"]) > 200
    share = _floats(new["pressure_share"])
    assert 0.5 < np.median(share) < 0.8 and share.min() > 0.0     # mixed groups, as made above
    _assert_same(new, old)


def test_special_targets_do_not_make_a_group(pressure_store, tmp_path):
    """A group kept with min_plots_per_radar plots is dropped when enough of them are special
    targets that fewer than min_plots_per_radar ordinary plots are left."""
    settings = RunSettings()
    new, old, keys = _groups(pressure_store, settings)
    _assert_same(new, old)
    pick = int(np.argmax(np.asarray(new["n_plots"]) >= settings.min_plots_per_radar + 4))
    aircraft_id, win, radar_id = keys[pick]
    n = int(new["n_plots"][pick])
    fragment_us = align_mod.window_params(settings)["fragment_us"]
    db = tmp_path / "special.duckdb"
    shutil.copy(pressure_store, db)
    con = duckdb.connect(str(db))
    try:
        con.execute("""UPDATE plots SET report_type = 'modes roll-call [field monitor]'
                       WHERE rowid IN (SELECT rowid FROM plots
                                       WHERE aircraft_id = ? AND radar_id = ?
                                         AND CAST(floor(epoch_us(time) / ?) AS BIGINT) = ?
                                       ORDER BY time LIMIT ?)""",
                    [aircraft_id, radar_id, fragment_us, win, n - settings.min_plots_per_radar + 1])
    finally:
        con.close()
    new2, old2, keys2 = _groups(db, settings)
    _assert_same(new2, old2)
    assert (aircraft_id, win, radar_id) not in keys2
    assert len(keys2) < len(keys)


def test_geometric_world_has_no_pressure_figures(tmp_path):
    """Without pressure-only plots the pass skips their work: share 0, figures NULL, as the join."""
    db = simulated_store(tmp_path, {"seed": 4, "n_radars": 6, "hours": 0.25})
    new, old, _ = _groups(db, RunSettings())
    _assert_same(new, old)
    assert not np.any(_floats(new["pressure_share"]))
    assert np.all(np.isnan(_floats(new["pressure_ft"])))


def test_numbering_skips_dropped_fragments_in_a_slice(pressure_store):
    """The gid and fid numbering (each fragment's first gid counted over the fragments kept
    before it) is the old SQL's when min_radars 3 drops fragments between kept ones, on a
    time slice that starts and ends inside fragments; then every fid's gids are one run in
    radar_id order."""
    con = duckdb.connect(str(pressure_store), read_only=True)
    try:
        t0, t1 = con.execute("SELECT min(time), max(time) FROM plots").fetchall()[0]
        settings = RunSettings(min_radars=3, time_from=t0 + (t1 - t0) / 5, time_to=t1 - (t1 - t0) / 7)
        pairs = duckdb.connect(str(pressure_store), read_only=True)
        try:
            align_mod.form_groups(pairs, RunSettings(time_from=settings.time_from, time_to=settings.time_to))
            per_fragment = pairs.execute("SELECT count(*) FROM frag_groups GROUP BY fid").fetchnumpy()
        finally:
            pairs.close()
        align_mod.form_groups(con, settings)
        _assert_groups_are_the_old_sql_s(con, settings)
        got = con.execute("SELECT gid, fid, radar_id FROM frag_groups ORDER BY gid").fetchnumpy()
    finally:
        con.close()
    two = int(np.sum(per_fragment["count_star()"] == 2))
    assert two > 20                                   # fragments of two radars: kept above, dropped here
    assert np.all(np.diff(got["fid"]) >= 0) and np.array_equal(np.unique(got["fid"]), np.arange(got["fid"][-1] + 1))
    same = np.diff(got["fid"]) == 0
    assert np.all(got["radar_id"][1:][same] > got["radar_id"][:-1][same])
    assert np.bincount(got["fid"]).min() >= 3
