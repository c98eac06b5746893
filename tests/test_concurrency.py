"""Readers during a run, Ctrl-C, SIGKILL, failed runs: the store stays usable and intact.

A run is slowed down deterministically by a small wrapper around the CLI that
makes the alignment stage wait (after the run is recorded as 'running' and
while it reads through its read-only connection), and that writes a marker
file when it gets there.
"""
from __future__ import annotations

import datetime as dt
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import pytest


from conftest import query, cli, simulated_run_store, RADALIGN

SMALL = dict(seed=5, n_radars=6, hours=0.3, n_aircraft_concurrent=60)

# Runs the real CLI with a hook: the named stage waits RADALIGN_TEST_SLOW_S seconds, or
# until the file "<marker>.release" exists (first call only), after writing "<stage>"
# to the marker file.  The release lets a test hold a run for as long as its own
# steps take on a loaded machine, and no longer.
HOOK = r'''
import os, sys, time
stage = os.environ["RADALIGN_TEST_STAGE"]
marker = os.environ["RADALIGN_TEST_MARKER"]
slow_s = float(os.environ["RADALIGN_TEST_SLOW_S"])
calls = []

def slowed(real):
    def wrapper(*args, **kwargs):
        if stage == "write":                      # inside the results transaction
            out = real(*args, **kwargs)
        if not calls:
            calls.append(1)
            with open(marker, "a") as fh:
                fh.write(stage + "\n")
            deadline = time.monotonic() + slow_s
            while time.monotonic() < deadline and not os.path.exists(marker + ".release"):
                time.sleep(0.02)
        return out if stage == "write" else real(*args, **kwargs)
    return wrapper

if stage == "align":
    import pipeline.estimate.align as mod
    mod.align = slowed(mod.align)
else:
    import pipeline.results as mod
    mod.insert_result_tables = slowed(mod.insert_result_tables)
from pipeline.cli import main
sys.argv[0] = "radalign"
main()
'''




def results_of(db, run_id):
    return query(db, "SELECT * FROM radar_bias WHERE run_id = ? ORDER BY radar_id", [run_id])


@pytest.fixture(scope="module")
def base_db(tmp_path_factory):
    """A store with one day of plots and one successful run."""
    return simulated_run_store(tmp_path_factory.mktemp("base"), SMALL)


@pytest.fixture
def db(base_db, tmp_path):
    path = tmp_path / "radalign.duckdb"
    shutil.copy(base_db, path)
    return path


def start_slow_run(db: Path, tmp_path: Path, *, stage="align", slow_s=60.0, args=()):
    """Start `radalign run` slowed at ``stage``; return (process, marker) once it got there."""
    hook = tmp_path / "slow_radalign.py"
    hook.write_text(HOOK)
    marker = tmp_path / "marker.txt"
    env = dict(os.environ, RADALIGN_TEST_STAGE=stage, RADALIGN_TEST_MARKER=str(marker),
               RADALIGN_TEST_SLOW_S=str(slow_s))
    proc = subprocess.Popen([sys.executable, str(hook), "run", "--db", str(db), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not marker.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended before reaching {stage}: {proc.returncode}\n{out}\n{err}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"the run did not reach {stage} within 30 s")
        time.sleep(0.02)
    return proc, marker


def test_query_answered_during_a_run(db, tmp_path):
    before = results_of(db, 1)
    proc, marker = start_slow_run(db, tmp_path, slow_s=300.0)  # held until released below
    try:
        res = cli("sql", "--db", db, "SELECT run_id, status FROM runs ORDER BY run_id", "--format", "csv")
        # Answered while the run is still in progress: the query did not wait for
        # the run's lock (a wall-clock bound would only measure the machine's load).
        assert proc.poll() is None, "the run should still be in progress"
        assert res.returncode == 0, res.stderr
        assert res.stdout.splitlines() == ["run_id,status", "1,success", "2,running"]
        res = cli("history", "--db", db, "--radar", "R01")
        assert res.returncode == 0 and res.stdout.splitlines()[-1] == "(1 row)"
        res = cli("export", "--db", db, "--out", tmp_path / "exp")
        assert res.returncode == 0 and (tmp_path / "exp" / "run1_radar_bias.csv").is_file()
        assert proc.poll() is None, "the run should still be in progress"
    finally:
        Path(f"{marker}.release").touch()
        out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert query(db, "SELECT status FROM runs WHERE run_id = 2")[0][0] == "success"
    assert results_of(db, 1) == before


def test_reader_waits_for_a_writer_then_says_so(db, tmp_path):
    """A writer holding the file: a reader retries briefly, then a clear message, exit 1."""
    # The writer holds the file until its stdin closes (no sleep to outlast a slow CLI start).
    holder = subprocess.Popen(
        [sys.executable, "-c", "import duckdb, sys; con = duckdb.connect(sys.argv[1]); "
                               "print('locked', flush=True); sys.stdin.read()", str(db)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        res = cli("sql", "--db", db, "--wait", "0.5", "SELECT count(*) FROM runs")
        assert res.returncode == 1
        assert "locked by another process" in res.stderr and "Traceback" not in res.stderr
        # With a longer wait the reader gets in once the writer is gone.
        reader = subprocess.Popen([RADALIGN, "sql", "--db", str(db), "--wait", "120",
                                   "SELECT count(*) AS n FROM runs", "--format", "json"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)                      # let it start retrying against the lock
        assert reader.poll() is None, "the reader should be waiting for the writer"
        holder.stdin.close()
        holder.wait(timeout=60)
        out, err = reader.communicate(timeout=180)
        assert reader.returncode == 0, err
        assert '"n": 1' in out
    finally:
        holder.kill()
        holder.wait()


def test_ctrl_c_marks_the_run_interrupted(db, tmp_path):
    before = results_of(db, 1)
    proc, _ = start_slow_run(db, tmp_path)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    status, message, finished = query(db, "SELECT status, message, finished_at FROM runs WHERE run_id = 2")[0]
    assert status == "interrupted" and "Ctrl-C" in message and finished is not None
    assert results_of(db, 2) == []
    assert results_of(db, 1) == before
    res = cli("run", "--db", db)
    assert res.returncode == 0, res.stderr
    assert query(db, "SELECT run_id, status FROM runs ORDER BY run_id") == [
        (1, "success"), (2, "interrupted"), (3, "success")]


@pytest.mark.parametrize("stage", ["align", "write"])
def test_sigkill_then_rerun(db, tmp_path, stage):
    """Killed while computing, or inside the transaction writing its results."""
    before = results_of(db, 1)
    proc, _ = start_slow_run(db, tmp_path, stage=stage)
    proc.kill()
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    # The killed run is not a success, has no results, and the earlier run is intact.
    # (killed inside the write transaction: all of it rolled back, the row is still 'running')
    assert query(db, "SELECT status FROM runs WHERE run_id = 2") == [("running",)]
    assert results_of(db, 2) == []
    assert results_of(db, 1) == before
    res = cli("sql", "--db", db, "SELECT count(*) AS n FROM latest_radar_bias", "--format", "csv")
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[1] == str(len(before))
    # The next run works and marks the killed one incomplete.
    res = cli("run", "--db", db)
    assert res.returncode == 0, res.stderr
    runs = dict(query(db, "SELECT run_id, status FROM runs"))
    assert runs[1] == "success" and runs[max(runs)] == "success"
    assert runs[2] == "incomplete"
    assert "killed" in query(db, "SELECT message FROM runs WHERE run_id = 2")[0][0]
    assert results_of(db, 2) == []
    assert query(db, "SELECT status FROM runs WHERE status = 'running'") == []


def test_failed_run_keeps_earlier_results(db):
    before = results_of(db, 1)
    res = cli("run", "--db", db, "--from", "2030-01-01", "--to", "2030-01-02")
    assert res.returncode == 1
    assert "Error: no plots between" in res.stderr and "Traceback" not in res.stderr
    status, message = query(db, "SELECT status, message FROM runs WHERE run_id = 2")[0]
    assert status == "failed" and "nothing to calibrate" in message
    assert results_of(db, 1) == before
    res = cli("export", "--db", db, "--out", db.parent / "exp")      # the latest *successful* run
    assert res.returncode == 0 and (db.parent / "exp" / "run1_radar_bias.csv").is_file()
    res = cli("run", "--db", db)
    assert res.returncode == 0, res.stderr
    assert query(db, "SELECT status FROM runs WHERE run_id = 3")[0][0] == "success"
