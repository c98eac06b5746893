"""Clock-offset alerts and history are gauge-free: a radar dropping out raises no false alerts.

Radars alone fix only differences of clock offsets; with the mean-zero gauge,
one radar becoming not estimable shifts every other radar's stored offset by
its share of the mean.  Two stored runs of one database: day 2 loses a radar
(no plots) and one radar's clock jumps by 0.2 s.
"""
from __future__ import annotations

import datetime as dt

import pyarrow.compute as pc
import pytest

from conftest import ingest_tables, query
from pipeline import run as run_mod
from pipeline import sim
from pipeline.jobs import alerts, history
from pipeline.settings import RunSettings

SMALL = dict(seed=3, n_radars=6, hours=0.3, n_aircraft_concurrent=60)
JUMP_S = 0.2
JUMPER = "R02"


def _day(day: int, **kw):
    start = dt.datetime(2026, 1, day, 6, 0, tzinfo=dt.timezone.utc)
    return sim.simulate_scenario(sim.ScenarioConfig(start_time=start, **SMALL, **kw))


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gauge")
    db = tmp / "g.duckdb"
    first = _day(15)
    truth = {r["radar_id"]: r["time_offset_s"] for r in first.truth["radars"]}
    # The radar that drops out: the one whose clock is furthest from the mean,
    # so that the mean-zero gauge moves the others most when it goes.
    mean = sum(truth.values()) / len(truth)
    gone = max((r for r in truth if r != JUMPER), key=lambda r: abs(truth[r] - mean))
    jumper_index = [r["radar_id"] for r in first.truth["radars"]].index(JUMPER)
    second = _day(16, biases={jumper_index: {"time_offset_s": truth[JUMPER] + JUMP_S}})
    plots2 = second.plots.filter(pc.not_equal(second.plots.column("radar_id"), gone))
    ingest_tables(db, first.plots, first.sites, tmp / "d1")
    ingest_tables(db, plots2, second.sites, tmp / "d2")
    window = lambda d: dict(time_from=dt.datetime(2026, 1, d, 6), time_to=dt.datetime(2026, 1, d, 7))
    r1 = run_mod.run(db, RunSettings(refractivity_n0=0.0, **window(15)))
    r2 = run_mod.run(db, RunSettings(refractivity_n0=0.0, **window(16)))
    return db, r1, r2, gone


def test_stored_offsets_shift_with_the_gauge_when_a_radar_drops_out(two_runs):
    """The premise: compared naively, steady radars' stored offsets moved beyond the threshold."""
    db, r1, r2, gone = two_runs
    rows = dict(query(db, "SELECT radar_id, max(time_offset_s) FILTER (WHERE run_id = ?) - "
                          "max(time_offset_s) FILTER (WHERE run_id = ?) FROM radar_time_offset "
                          "GROUP BY radar_id", [r2.run_id, r1.run_id]))
    steady = [r for r in rows if r not in (gone, JUMPER)]
    assert rows[gone] is None
    assert max(abs(rows[r]) for r in steady) > alerts.Thresholds().time_offset_s


def test_no_false_clock_alerts_and_the_real_jump_alerts(two_runs):
    db, r1, r2, gone = two_runs
    found = alerts.check_run(db, r2.run_id)
    by_kind = {}
    for a in found:
        by_kind.setdefault(a.kind, []).append(a)
    moved = by_kind.get("time_offset", [])
    assert [a.radar_id for a in moved] == [JUMPER], [a.message for a in found]
    assert moved[0].change == pytest.approx(JUMP_S, abs=0.02)
    assert {a.radar_id for a in by_kind.get("not_estimable", [])} == {gone}
    assert {a.radar_id for a in by_kind.get("time_offset_not_estimable", [])} == {gone}


def test_history_clock_changes_are_gauge_free(two_runs):
    db, r1, r2, gone = two_runs
    table = history.bias_history(db)
    cols, rows = table.column_names, list(zip(*table.to_pydict().values()))
    rid, run, change = cols.index("radar_id"), cols.index("run_id"), cols.index("time_offset_change_s")
    changes = {r[rid]: r[change] for r in rows if r[run] == r2.run_id}
    assert changes[JUMPER] == pytest.approx(JUMP_S, abs=0.02)
    assert all(abs(v) < 0.02 for r, v in changes.items() if r not in (gone, JUMPER)), changes
    # One radar's history gives the same change as the whole table's.
    rows1 = list(zip(*history.bias_history(db, JUMPER).to_pydict().values()))
    assert [r for r in rows1 if r[run] == r2.run_id][0][change] == changes[JUMPER]
