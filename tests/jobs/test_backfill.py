"""radalign backfill: one run per day on Dask, equal to single-day runs; failures, skips, Ctrl-C."""
from __future__ import annotations

import datetime as dt
import json
import math
import shutil

import pytest

from conftest import cli, query
from pipeline.errors import InputError, Interrupted
from pipeline.jobs import backfill as bf
from pipeline.jobs.backfill_archive import day_of_path, files_by_day, write_daily_archive

DAY1 = dt.date(2026, 1, 15)
DAYS = [DAY1 + dt.timedelta(days=k) for k in range(3)]
END = DAYS[-1] + dt.timedelta(days=1)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """Three days of a 4-radar network, 0.2 h a day, in date=YYYY-MM-DD folders."""
    root = tmp_path_factory.mktemp("archive")
    write_daily_archive(root, DAY1, len(DAYS), hours_per_day=0.2, n_radars=4, seed=3)
    return root


def _backfill(db, archive, **kw):
    """A backfill on a LocalCluster of two threads in this process (quick to start)."""
    kw.setdefault("n_workers", 2)
    return bf.backfill(db, DAY1, END, str(archive / "date=*" / "*.parquet"), archive / "sites.csv",
                       processes=False, **kw)


@pytest.fixture(scope="module")
def backfilled(archive, tmp_path_factory):
    db = tmp_path_factory.mktemp("bf") / "bf.duckdb"
    return db, _backfill(db, archive)


@pytest.fixture(scope="module")
def single_day_runs(archive, tmp_path_factory):
    """The reference: every file ingested into one store, then `radalign run --from D --to D+1` per day."""
    db = tmp_path_factory.mktemp("ref") / "ref.duckdb"
    r = cli("ingest", archive / "date=*" / "*.parquet", "--sites", archive / "sites.csv", "--db", db)
    assert r.returncode == 0, r.stderr
    run_ids = {}
    for day in DAYS:
        r = cli("run", "--from", day.isoformat(), "--to", (day + dt.timedelta(days=1)).isoformat(), "--db", db)
        assert r.returncode == 0, r.stderr
        run_ids[day] = query(db, "SELECT max(run_id) FROM runs")[0][0]
    return db, run_ids


def _rows(db, table, run_id):
    rows = query(db, f"SELECT * EXCLUDE (run_id) FROM {table} WHERE run_id = ? ORDER BY radar_id", [run_id])
    assert rows, f"no {table} rows for run {run_id}"
    return rows


def _assert_rows_close(got, want, tol=1e-9):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert len(g) == len(w)
        for a, b in zip(g, w):
            if isinstance(a, float) and isinstance(b, float):
                assert math.isclose(a, b, rel_tol=tol, abs_tol=tol), (g, w)
            else:
                assert a == b, (g, w)


def test_each_day_equals_a_single_day_run(backfilled, single_day_runs):
    db, summary = backfilled
    ref_db, ref_ids = single_day_runs
    assert summary.ok and [d.status for d in summary.days] == ["success"] * 3
    assert [d.day for d in summary.days] == DAYS
    for d in summary.days:
        for table in ("radar_bias", "radar_time_offset"):
            _assert_rows_close(_rows(db, table, d.run_id), _rows(ref_db, table, ref_ids[d.day]))
        # Every radar of this small network is estimable, and the other tables came too.
        assert all(r[0] for r in query(db, "SELECT estimable FROM radar_bias WHERE run_id = ?", [d.run_id]))
        for table in ("fragment", "fragment_radar", "alignment_pair", "pair_time_offset", "run_iterations"):
            n = query(db, f"SELECT count(*) FROM {table} WHERE run_id = ?", [d.run_id])[0][0]
            n_ref = query(ref_db, f"SELECT count(*) FROM {table} WHERE run_id = ?", [ref_ids[d.day]])[0][0]
            assert n == n_ref > 0, table


def test_runs_record_the_backfill_and_its_day(backfilled, single_day_runs):
    db, summary = backfilled
    ref_db, ref_ids = single_day_runs
    rows = query(db, "SELECT run_id, status, workflow, time_from, time_to, n_plots, converged, message "
                     "FROM runs ORDER BY time_from")
    assert [r[1:5] for r in rows] == [("success", "backfill", dt.datetime(d.year, d.month, d.day),
                                       dt.datetime(d.year, d.month, d.day) + dt.timedelta(days=1)) for d in DAYS]
    for (run_id, *_rest, n_plots, converged, message), day in zip(rows, DAYS):
        ref = query(ref_db, "SELECT n_plots, converged FROM runs WHERE run_id = ?", [ref_ids[day]])[0]
        assert (n_plots, converged) == ref and message is None
    # The store's sites came from --sites; latest_* views see the backfilled runs.
    assert query(db, "SELECT count(*) FROM sites")[0][0] == 4
    assert query(db, "SELECT count(DISTINCT run_id) FROM latest_radar_bias")[0][0] == 1


def test_done_days_are_skipped_unless_forced(backfilled, archive, tmp_path):
    db = tmp_path / "again.duckdb"
    shutil.copy(backfilled[0], db)
    # Through the CLI: nothing to compute, no cluster started, exit 0.
    r = cli("backfill", "--from", DAY1, "--to", END, "--plots", archive / "date=*" / "*.parquet",
            "--sites", archive / "sites.csv", "--db", db)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(" skipped ") == 3 and "Dask" not in r.stderr
    for d in backfilled[1].days:
        assert f"{d.day}: skipped (run {d.run_id} did it with the same settings and files" in r.stderr
    assert query(db, "SELECT count(*) FROM runs")[0][0] == 3
    forced = _backfill(db, archive, force=True, n_workers=1)
    assert [d.status for d in forced.days] == ["success"] * 3
    assert query(db, "SELECT count(*) FROM runs WHERE status = 'success'")[0][0] == 6
    for old, new in zip(backfilled[1].days, forced.days):
        _assert_rows_close(_rows(db, "radar_bias", new.run_id), _rows(db, "radar_bias", old.run_id))


def test_failed_days_are_recorded_and_the_others_go_on(archive, tmp_path):
    """Through the CLI (a real local cluster of worker processes): a corrupt file, a day without files."""
    bad = tmp_path / "archive"
    shutil.copytree(archive, bad)
    corrupt = bad / f"date={DAYS[1]}" / "zz-corrupt.parquet"
    corrupt.write_bytes(b"PAR1 this is not a parquet file PAR1")
    db = tmp_path / "f.duckdb"
    r = cli("backfill", "--from", DAY1, "--to", END + dt.timedelta(days=1), "--plots",
            bad / "date=*" / "*.parquet", "--sites", bad / "sites.csv", "--workers", "1", "--db", db,
            timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Error: 2 of 4 days failed" in r.stderr
    rows = query(db, "SELECT time_from, status, message FROM runs ORDER BY time_from")
    assert [s for _, s, _ in rows] == ["success", "failed", "success", "failed"]
    assert str(corrupt) in rows[1][2] and "cannot read as parquet" in rows[1][2]
    assert rows[3][2] == "no plot files for this day"
    # Failed days are not "done": a second backfill retries them only.
    corrupt.unlink()
    again = bf.backfill(db, DAY1, END, str(bad / "date=*" / "*.parquet"), n_workers=1, processes=False)
    assert [d.status for d in again.days] == ["skipped", "success", "skipped"]
    rows = query(db, "SELECT time_from, status FROM runs WHERE run_id > 4 ORDER BY run_id")
    assert rows == [(dt.datetime(DAYS[1].year, DAYS[1].month, DAYS[1].day), "success")]


def test_ctrl_c_cancels_and_marks_the_runs_in_flight_interrupted(archive, tmp_path, monkeypatch):
    db = tmp_path / "i.duckdb"
    real_finish = bf.run_mod.finish_run
    calls = []

    def interrupted_while_writing(*args, **kwargs):
        calls.append(args)
        raise KeyboardInterrupt          # Ctrl-C while the first day's results are written

    monkeypatch.setattr(bf.run_mod, "finish_run", interrupted_while_writing)
    with pytest.raises(Interrupted, match="backfill interrupted"):
        _backfill(db, archive)
    monkeypatch.setattr(bf.run_mod, "finish_run", real_finish)
    assert len(calls) == 1
    # The first day to finish was being written (rolled back), the others in flight
    # (the third was sent to the worker the first freed): every run is interrupted.
    rows = query(db, "SELECT status, message, finished_at IS NOT NULL FROM runs ORDER BY run_id")
    assert rows == [("interrupted", "interrupted by the user (Ctrl-C)", True)] * 3
    assert query(db, "SELECT count(*) FROM radar_bias")[0][0] == 0
    # Interrupted days are done again next time; nothing is left running.
    again = _backfill(db, archive)
    assert [d.status for d in again.days] == ["success"] * 3
    assert query(db, "SELECT count(*) FROM runs WHERE status = 'running'")[0][0] == 0


def test_archive_layout_and_usage_errors(archive, tmp_path):
    assert day_of_path(archive / "date=2026-01-16" / "x.parquet") == dt.date(2026, 1, 16)
    assert day_of_path(archive / "x.parquet") is None
    days = files_by_day(str(archive / "date=*" / "*.parquet"))
    # The first plots of a day, stamped by a radar whose clock is behind, fall on the day before.
    assert sorted(days) == [DAY1 - dt.timedelta(days=1)] + DAYS
    assert all(p.is_absolute() for ps in days.values() for p in ps)
    stray = tmp_path / "stray.parquet"
    stray.write_bytes(b"")
    with pytest.raises(InputError, match="stray.parquet: not in a date=YYYY-MM-DD folder"):
        files_by_day(str(stray))
    with pytest.raises(InputError, match="no file matches"):
        files_by_day(str(tmp_path / "none" / "*.parquet"))
    with pytest.raises(InputError, match="is not before --to"):
        bf.day_range(DAY1, DAY1)
    r = cli("backfill", "--from", DAY1, "--to", END, "--plots", archive / "date=*" / "*.parquet",
            "--scheduler", "tcp://127.0.0.1:1", "--workers", "2", "--db", tmp_path / "u.duckdb")
    assert r.returncode == 2 and "Error: give --scheduler or --workers, not both" in r.stderr


def test_simulate_zone_km(tmp_path):
    """The national-network benchmark's option: the zone's diameter in km."""
    r = cli("simulate", tmp_path / "s", "--radars", "3", "--hours", "0.02", "--zone-km", "600")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "s" / "truth.json").read_text())["zone_km"] == 600.0
    r = cli("simulate", tmp_path / "t", "--zone-km", "0")
    assert r.returncode == 2 and "Error: --zone-km must be > 0, got 0.0" in r.stderr
