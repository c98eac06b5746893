"""A run says what happened (issue 12, section 4): too few estimable radars fail the run;
a time reference that is not estimable falls back to the mean-zero gauge with a warning."""
from __future__ import annotations

import datetime as dt
import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from conftest import cli, ingest_tables, query
from pipeline import sim

SMALL = dict(seed=2, n_radars=6, hours=0.3, n_aircraft_concurrent=80)
START = dt.datetime(2026, 1, 15)


@pytest.fixture(scope="module")
def small_case():
    return sim.simulate_scenario(sim.ScenarioConfig(**SMALL))


def test_two_minute_window_fails_the_run_saying_why(tmp_path):
    """Two minutes of light traffic: a few fragments, no radar with enough of them."""
    case = sim.simulate_scenario(sim.ScenarioConfig(**{**SMALL, "n_aircraft_concurrent": 20}))
    db = tmp_path / "w.duckdb"
    ingest_tables(db, case.plots, case.sites, tmp_path)
    t0 = START + dt.timedelta(minutes=10)
    res = cli("run", "--db", db, "--from", t0.isoformat(), "--to", (t0 + dt.timedelta(minutes=2)).isoformat())
    assert res.returncode == 1, res.stderr
    assert "radars are estimable, at least two are needed" in res.stderr
    assert "too little overlap" in res.stderr
    status, message = query(db, "SELECT status, message FROM runs ORDER BY run_id DESC LIMIT 1")[0]
    assert status == "failed" and "at least two are needed" in message
    # No results stored for it, and the latest_* views do not show it.
    assert query(db, "SELECT count(*) FROM latest_radar_bias") == [(0,)]


def test_time_reference_not_estimable_falls_back_with_a_warning(small_case, tmp_path):
    plots = small_case.plots
    victim = "R04"
    mine = plots.filter(pc.equal(plots.column("radar_id"), victim))
    few = pa.array(sorted(set(mine.column("aircraft_id").to_pylist()))[:2])
    early = pc.less(plots.column("time"), pa.scalar(START + dt.timedelta(minutes=4), plots.schema.field("time").type))
    keep = pc.or_(pc.not_equal(plots.column("radar_id"), victim),
                  pc.and_(early, pc.is_in(plots.column("aircraft_id"), value_set=few)))
    db = tmp_path / "ref.duckdb"
    ingest_tables(db, plots.filter(keep), small_case.sites, tmp_path)
    res = cli("run", "--db", db, "--time-reference", victim)
    assert res.returncode == 0, res.stderr
    assert f"--time-reference {victim}: its biases are not estimable" in res.stderr
    run_id, status, warnings = query(db, "SELECT run_id, status, warnings FROM runs ORDER BY run_id DESC LIMIT 1")[0]
    assert status == "success"
    texts = json.loads(warnings)
    assert len(texts) == 1 and "mean-zero gauge" in texts[0]
    rows = query(db, "SELECT b.radar_id, b.estimable, t.time_offset_s FROM latest_radar_bias b "
                     "JOIN latest_radar_time_offset t USING (radar_id) ORDER BY radar_id")
    est = {r: off for r, ok, off in rows if ok}
    assert victim not in est and len(est) == 5
    assert abs(np.mean(list(est.values()))) < 1e-9          # the mean-zero gauge
    # The solver's safeguards are counted per iteration (none needed here).
    counts = query(db, "SELECT groups_not_finite, damped_steps FROM run_iterations WHERE run_id = ?", [run_id])
    assert counts and all(g == 0 and d >= 0 for g, d in counts)
    report = cli("report", "--db", db, "--out", tmp_path / "r.html")
    assert report.returncode == 0, report.stderr
    assert f"Run warning: --time-reference {victim}" in (tmp_path / "r.html").read_text()
