"""CAT048 report types: test, simulated and field-monitor targets are stored but left out of
fragments (and counted in the run summary); PSR-only plots are stored, not associable."""
from __future__ import annotations

import datetime as dt

import pyarrow as pa
import pyarrow.csv as pacsv
import pytest

from asterix_fixtures import cat048, frame_blocks
from conftest import query
from pipeline import results
from pipeline.estimate import align as align_mod
from pipeline.settings import RunSettings
from pipeline.store import ingest
from pipeline.store.db import connect

T0 = dt.datetime(2026, 1, 15, 9, 0, tzinfo=dt.timezone.utc)   # on the 150-s fragment grid
SITES = pa.table({"radar_id": ["R1", "R2"], "lat_deg": [52.0, 52.5], "lon_deg": [4.0, 5.0],
                  "height_m": [10.0, 20.0], "sac": [30, 30], "sic": [1, 2]})


def record(spec, sic, t_s, address, fl4, typ=5, sim=0, rab=0, tst=0):
    tod = round(((t_s - T0.replace(hour=0).timestamp()) % 86400) * 128)
    first = (("TYP", typ), ("SIM", sim), 0, 0, ("RAB", rab))
    items = {"010": (("SAC", 30), ("SIC", sic)), "140": tod,
             "020": (first + (None,),) if not tst else (first + (None,), (("TST", 1), 0, 0, 0, 0, 0, None)),
             "040": (("RHO", 20000 + int(t_s) % 100), ("THETA", 1000 + int(t_s) % 50))}
    if fl4 is not None:
        items["090"] = (0, 0, ("FL", fl4))
    if address is not None:
        items["220"] = address
    return spec.cv_record.create(items)


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    folder = tmp_path_factory.mktemp("types")
    spec = cat048()
    recs = []
    for k in range(20):
        t = T0.timestamp() + 4 * k
        for sic in (1, 2):
            recs.append(record(spec, sic, t, 0x4CA1F2, 1400))                  # an aircraft
            recs.append(record(spec, sic, t + 0.5, 0x4CA1F3, 1400, tst=1))    # a test target
            recs.append(record(spec, sic, t + 1.0, 0x4CA1F4, 1400, sim=1))    # a simulated target
            recs.append(record(spec, sic, t + 1.5, 0x4CA1F5, 1400, rab=1))    # a field monitor
        if k < 10:
            recs.append(record(spec, 1, t + 2.0, None, None, typ=1))           # PSR only
    blocks = [(spec.create(recs[i:i + 20]).unparse().to_bytes(), T0.timestamp() + i) for i in range(0, len(recs), 20)]
    (folder / "a.ast").write_bytes(frame_blocks(blocks, "raw"))
    pacsv.write_csv(SITES, folder / "sites.csv")
    db = folder / "s.duckdb"
    s = ingest.ingest(db, [str(folder / "a.ast")], folder / "sites.csv", date=T0.date())
    return db, s


def test_every_kind_stored_psr_only_not_associable(stored):
    db, s = stored
    assert (s.files[0].rows_stored, s.files[0].rows_rejected) == (170, 0)
    kinds = dict(query(db, "SELECT report_type, count(*) FROM plots GROUP BY 1"))
    assert kinds == {"modes roll-call": 40, "modes roll-call [test]": 40, "modes roll-call [simulated]": 40,
                     "modes roll-call [field monitor]": 40, "psr": 10}
    psr = query(db, "SELECT aircraft_id, associable, altitude_m, isfinite(lat_deg), isfinite(lon_deg), "
                    "range_m FROM plots WHERE report_type = 'psr'")
    assert len(psr) == 10
    assert all(r[:5] == (None, False, None, True, True) and r[5] > 100e3 for r in psr)


def test_special_targets_left_out_of_fragments(stored):
    db, _ = stored
    con = connect(db, read_only=True)
    try:
        align_mod.form_groups(con, RunSettings())
        groups = con.execute("SELECT aircraft_id, radar_id, n_plots FROM frag_groups ORDER BY 1, 2").fetchall()
    finally:
        con.close()
    # 80 s of plots inside one 150-s fragment, 20 per radar: only the aircraft
    assert groups == [("4CA1F2", "R1", 20), ("4CA1F2", "R2", 20)]


def test_run_summary_counts_what_was_left_out(stored, tmp_path):
    db, _ = stored
    con = connect(db)
    try:   # a finished run over the window (the solve itself has too few fragments to succeed here)
        con.execute("INSERT INTO runs (run_id, started_at, finished_at, status, n_iterations, converged, "
                    "n_fragments_used, n_plots, settings_json) VALUES (1, now(), now(), 'success', 1, true, 1, 40, '{}')")
    finally:
        con.close()
    text = results.bias_summary(db, 1)
    assert ("left out of fragments: 40 test-target, 40 simulated-target, 40 field-monitor, "
            "10 non-associable (no Mode S address) plots") in text


def test_psr_only_plots_placed_again_when_their_site_moves(stored, tmp_path):
    import shutil
    db = tmp_path / "moved.duckdb"
    shutil.copy(stored[0], db)
    before = query(db, "SELECT lat_deg, lon_deg FROM plots WHERE report_type = 'psr' ORDER BY time")
    moved = SITES.set_column(1, "lat_deg", pa.array([52.01, 52.5]))
    pacsv.write_csv(moved, tmp_path / "sites.csv")
    ingest.ingest(db, [], tmp_path / "sites.csv", update_sites=True)
    after = query(db, "SELECT lat_deg, lon_deg, altitude_m, height_source FROM plots "
                      "WHERE report_type = 'psr' ORDER BY time")
    assert len(after) == 10
    # at the antenna's height still: no height given, none stored
    assert all(a[2:] == (None, None) and a[0] == pytest.approx(b[0] + 0.01, abs=2e-3)
               for a, b in zip(after, before))


# The left-out counts as one scan of the plots joined with the run's window (the query before
# it was split into two scans with the window bound as constants): the reference.
_LEFT_OUT_ONE_SCAN = """
SELECT count(*) FILTER (WHERE contains(p.report_type, '[test]')),
       count(*) FILTER (WHERE contains(p.report_type, '[simulated]')),
       count(*) FILTER (WHERE contains(p.report_type, '[field monitor]')),
       count(*) FILTER (WHERE NOT p.associable)
FROM plots p, runs r
WHERE r.run_id = ? AND (r.time_from IS NULL OR p.time >= r.time_from)
  AND (r.time_to IS NULL OR p.time < r.time_to) AND (NOT p.associable OR p.report_type LIKE '%[%')"""


@pytest.mark.parametrize("window_s", [(None, None), (20.0, None), (None, 41.0), (10.2, 60.7), (90.0, None)])
def test_left_out_counts_follow_the_run_s_window(stored, tmp_path, window_s):
    """The summary's left-out counts are those of the plots in the run's window [time_from, time_to)
    (run 99 beside the fixture's run 1, which another test may have added)."""
    import shutil
    db = tmp_path / "window.duckdb"
    shutil.copy(stored[0], db)
    bounds = [None if s is None else (T0 + dt.timedelta(seconds=s)).replace(tzinfo=None) for s in window_s]
    con = connect(db)
    try:
        con.execute("INSERT INTO runs (run_id, started_at, finished_at, status, n_iterations, converged, "
                    "n_fragments_used, n_plots, settings_json, time_from, time_to) "
                    "VALUES (99, now(), now(), 'success', 1, true, 1, 40, '{}', ?, ?)", bounds)
        expected = con.execute(_LEFT_OUT_ONE_SCAN, [99]).fetchall()[0]
    finally:
        con.close()
    text = results.bias_summary(db, 99)
    kinds = [f"{n} {what}" for n, what in zip(expected, ("test-target", "simulated-target", "field-monitor",
                                                         "non-associable (no Mode S address)")) if n]
    if kinds:
        assert f"left out of fragments: {', '.join(kinds)} plots\n" in text
    else:
        assert "left out of fragments" not in text
    if window_s == (None, None):
        assert expected == (40, 40, 40, 10)
    if window_s == (10.2, 60.7):
        assert 0 < expected[0] < 40 and 0 < expected[3] < 10      # a window that cuts every kind
    if window_s == (90.0, None):
        assert expected == (0, 0, 0, 0)
