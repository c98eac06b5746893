"""The `run`, `sql`, `history` and `export` commands, and progress reporting."""
from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import os
import pty
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pyarrow.parquet as pq
import pytest

from pipeline.store import ingest
from pipeline import run as run_mod
from pipeline import sim as simulate
from pipeline.progress import Progress
from pipeline.settings import RunSettings
from conftest import query, cli, RADALIGN

SMALL = dict(seed=7, n_radars=5, hours=0.3, n_aircraft_concurrent=60)
START = dt.datetime(2026, 1, 15, 6, 0)




def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A store with plots and sites but no run yet, and a copy with one successful run."""
    folder = tmp_path_factory.mktemp("cli")
    simulate.simulate(folder / "sim", start_time=START.replace(tzinfo=dt.timezone.utc), **SMALL)
    empty = folder / "empty.duckdb"
    ingest.ingest(empty, [str(folder / "sim" / "plots.parquet")], folder / "sim" / "sites.csv")
    done = folder / "done.duckdb"
    shutil.copy(empty, done)
    assert run_mod.run(done, RunSettings()).status == "success"
    return empty, done


@pytest.fixture
def db(stored, tmp_path):
    path = tmp_path / "radalign.duckdb"
    shutil.copy(stored[1], path)
    return path


# ------------------------------------------------------------ sql

def test_sql_table_csv_json(db):
    q = "SELECT radar_id, round(azimuth_bias_deg, 3) AS az, estimable FROM latest_radar_bias ORDER BY radar_id"
    res = cli("sql", "--db", db, q)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].split() == ["radar_id", "az", "estimable"]
    assert set(lines[1]) <= {"-", " "}
    assert lines[2].startswith("R01") and lines[-1] == "(5 rows)"
    res = cli("sql", "--db", db, q, "--format", "csv")
    assert res.returncode == 0
    rows = res.stdout.splitlines()
    assert rows[0] == "radar_id,az,estimable" and len(rows) == 6 and rows[1].startswith("R01,")
    res = cli("sql", "--db", db, q, "--format", "json")
    assert res.returncode == 0
    data = json.loads(res.stdout)
    assert [r["radar_id"] for r in data] == ["R01", "R02", "R03", "R04", "R05"]
    assert all(isinstance(r["az"], float) and isinstance(r["estimable"], bool) for r in data)
    res = cli("sql", "--db", db, "SELECT started_at, NULL AS nothing FROM runs", "--format", "json")
    row = json.loads(res.stdout)[0]
    assert dt.datetime.fromisoformat(row["started_at"]) and row["nothing"] is None
    # one statement per call (tests/store/test_query.py); DESCRIBE/SHOW are queries too
    res = cli("sql", "--db", db, "SELECT 42 AS answer;", "--format", "csv")
    assert res.returncode == 0 and res.stdout.splitlines() == ["answer", "42"]
    res = cli("sql", "--db", db, "SHOW TABLES", "--format", "csv")
    assert "radar_bias" in res.stdout.splitlines()


@pytest.mark.parametrize("statement", [
    "DELETE FROM runs",
    "UPDATE radar_bias SET azimuth_bias_deg = 0",
    "INSERT INTO alerts VALUES (1, 'R01', 'x', 0, 0, 0, 0, 'x', now())",
    "DROP TABLE plots",
    "CREATE TABLE t AS SELECT 1",
    "CREATE TEMP TABLE t AS SELECT 1",
    "ALTER TABLE runs ADD COLUMN x INTEGER",
    "COPY runs TO 'out.csv'",
    "SELECT 1; DELETE FROM runs",
    "ATTACH 'other.duckdb' AS other",
    "CHECKPOINT; DROP VIEW latest_run",
])
def test_sql_is_read_only(db, statement, tmp_path):
    before = sha256(db)
    n_runs = query(db, "SELECT count(*) FROM runs")[0][0]
    res = cli("sql", "--db", db, statement, cwd=tmp_path)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert res.stderr.startswith("Error: ") and "read-only" in res.stderr
    assert "Traceback" not in res.stderr
    assert sha256(db) == before
    assert query(db, "SELECT count(*) FROM runs")[0][0] == n_runs
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "other.duckdb").exists()


def test_sql_errors_are_clear(db, tmp_path):
    res = cli("sql", "--db", db, "SELEC 1")
    assert res.returncode == 2 and "SQL error" in res.stderr and "Traceback" not in res.stderr
    res = cli("sql", "--db", db, "SELECT * FROM no_such_table")
    assert res.returncode == 2 and "no_such_table" in res.stderr
    res = cli("sql", "--db", db, "SELECT 1", "--format", "xml")
    assert res.returncode == 2 and "--format" in res.stderr
    res = cli("sql", "--db", tmp_path / "missing.duckdb", "SELECT 1")
    assert res.returncode == 2 and "does not exist" in res.stderr
    assert not (tmp_path / "missing.duckdb").exists()
    res = cli("sql", "--db", db, "  ")
    assert res.returncode == 2 and "Traceback" not in res.stderr


# ------------------------------------------------------------ history

def test_history(stored, db):
    res = cli("history", "--db", stored[0])            # no run yet
    assert res.returncode == 0 and res.stdout.splitlines()[-1] == "(0 rows)"
    assert cli("run", "--db", db).returncode == 0      # a second run on the same data
    res = cli("history", "--db", db, "--radar", "R02", "--format", "csv")
    assert res.returncode == 0, res.stderr
    rows = res.stdout.splitlines()
    header = rows[0].split(",")
    for col in ("run_id", "radar_id", "azimuth_bias_deg", "range_bias_m", "time_offset_s", "azimuth_change_deg"):
        assert col in header
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]
    change = rows[2].split(",")[header.index("azimuth_change_deg")]
    assert float(change) == 0.0
    res = cli("history", "--db", db, "--radar", "R99")
    assert res.returncode == 2 and "R99" in res.stderr and "R01" in res.stderr


# ------------------------------------------------------------ export

def test_export(stored, db, tmp_path):
    res = cli("export", "--db", stored[0], "--out", tmp_path / "none")
    assert res.returncode == 2 and "no successful run" in res.stderr
    assert cli("run", "--db", db).returncode == 0
    out = tmp_path / "exp"
    res = cli("export", "--db", db, "--out", out)
    assert res.returncode == 0, res.stderr
    names = sorted(p.name for p in out.iterdir())
    assert "run2_radar_bias.parquet" in names and "run2_radar_bias.csv" in names
    assert "run2_pair_time_offset.parquet" in names and "run2_fragment.parquet" in names
    assert all(n.startswith("run2_") for n in names)
    bias = pq.read_table(out / "run2_radar_bias.parquet")
    assert bias.num_rows == 5 and set(bias.column("run_id").to_pylist()) == {2}
    printed = res.stdout.splitlines()
    assert sorted(Path(p).name for p in printed) == names and all(Path(p).is_file() for p in printed)
    res = cli("export", "--db", db, "--out", out, "--run", "1")
    assert res.returncode == 0 and (out / "run1_radar_bias.csv").is_file()
    res = cli("export", "--db", db, "--out", out, "--run", "9")
    assert res.returncode == 2 and "no run 9" in res.stderr


# ------------------------------------------------------------ run: time window, progress

def test_run_time_window(db):
    t0, t1 = "2026-01-15T06:03:00Z", "2026-01-15T06:13:00Z"
    res = cli("run", "--db", db, "--from", t0, "--to", t1)
    assert res.returncode == 0, res.stderr
    row = query(db, "SELECT time_from, time_to, n_plots FROM runs WHERE run_id = 2")[0]
    assert row[:2] == (dt.datetime(2026, 1, 15, 6, 3), dt.datetime(2026, 1, 15, 6, 13))
    full = query(db, "SELECT n_plots FROM runs WHERE run_id = 1")[0][0]
    assert 0 < row[2] < full
    lo, hi = query(db, "SELECT min(start_time), max(end_time) FROM fragment WHERE run_id = 2")[0]
    assert lo >= dt.datetime(2026, 1, 15, 6, 3) and hi < dt.datetime(2026, 1, 15, 6, 13)
    res = cli("run", "--db", db, "--from", "yesterday-ish")
    assert res.returncode == 2 and "--from" in res.stderr
    res = cli("run", "--db", db, "--from", t1, "--to", t0)
    assert res.returncode == 2 and "not before" in res.stderr
    res = cli("run", "--db", db, "--date", "2026-13-01")
    assert res.returncode == 2 and "--date" in res.stderr
    res = cli("run", "--db", db, "--estimator", "fancy")
    assert res.returncode == 2 and "estimator" in res.stderr


def test_run_prints_plain_progress_when_not_a_terminal(db):
    res = cli("run", "--db", db, "--date", "2026-01-15")
    assert res.returncode == 0, res.stderr
    assert "iteration 1: alignment: done (" in res.stderr
    assert "clock offsets:" in res.stderr
    assert "\x1b[" not in res.stderr                          # no terminal control codes
    assert res.stdout.startswith("run 2: success")
    assert query(db, "SELECT time_from, time_to FROM runs WHERE run_id = 2")[0] == (
        dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 16))


def test_run_shows_progress_bars_on_a_terminal(db):
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen([RADALIGN, "run", "--db", str(db)], stdout=subprocess.PIPE, stderr=slave,
                                text=True)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        out, _ = proc.communicate(timeout=60)
    finally:
        os.close(master)
    err = b"".join(chunks).decode("utf-8", "replace")
    assert proc.returncode == 0, err
    assert "\x1b[" in err and "━" in err                       # rich bars
    assert "iteration 1: alignment" in err and "plots" in err
    assert "run 2 finished" in err                             # log lines still shown
    assert out.startswith("run 2: success")


def test_progress_plain_lines():
    now = [0.0]
    stream = io.StringIO()
    prog = Progress(stream, interactive=False, interval_s=5.0, clock=lambda: now[0])
    with prog:
        advance = prog("iteration 1: alignment", 1000)
        advance(100)
        now[0] = 6.0
        advance(300)
        now[0] = 7.0
        advance(100)                                           # within the interval: no line
        now[0] = 8.0
        advance(500)
        advance(10)                                            # after done: ignored
        prog.log("hello")
    assert stream.getvalue().splitlines() == [
        "iteration 1: alignment: 40% (400/1,000 plots, 6 s)",
        "iteration 1: alignment: done (1,000 plots, 8.0 s)",
        "hello"]


def test_progress_bars_render():
    stream = io.StringIO()
    with Progress(stream, interactive=True) as prog:
        advance = prog("final alignment", 200)
        advance(200)
        prog.log("a log line")
    text = stream.getvalue()
    assert "final alignment" in text and "200/200" in text and "a log line" in text
    # not a TTY, nothing forced: plain mode
    assert Progress(io.StringIO()).interactive is False
