"""Soak (bounded): four `radalign sql` readers in a loop while a run and then an ingest go on.

Every reader call is answered, or told the store is locked, within its wait;
no answer shows a half-written state; afterwards the store opens and its
counts match what the run and the ingest report.  Bounded: the readers stop
when the writers are done (about 15 s on a quiet 2-core machine), and every
process has a timeout.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from pipeline import api
from pipeline import sim as simulate
from conftest import RADALIGN, query

N_READERS = 4
WAIT_S = 3.0
# What one call may take beyond its wait: the query itself, on a shared, loaded machine.
MARGIN_S = 10.0
DEADLINE_S = 120.0          # the writers' limit on a loaded machine; quiet, the whole test takes ~15 s
PAUSE_S = 0.1               # between a reader's calls
READ = ("SELECT (SELECT count(*) FROM plots) AS n_plots, "
        "(SELECT count(*) FROM runs WHERE status = 'success') AS n_success, "
        "(SELECT count(*) FROM radar_bias) AS n_bias")

# One reader: a process that calls the real `radalign sql` command (typer's runner,
# so the interpreter's start-up is paid once, not in every call's wait) until the
# stop file appears; one JSON line per call.
READER = r"""
import json, sys, time, os
from typer.testing import CliRunner
from pipeline.cli import app
db, query, wait, pause, stop, out = sys.argv[1:7]
runner = CliRunner()
with open(out, "w") as fh:
    while not os.path.exists(stop):
        t0, m0 = time.time(), time.monotonic()
        res = runner.invoke(app, ["sql", "--db", db, query, "--format", "csv", "--wait", wait])
        fh.write(json.dumps({"start": t0, "took": time.monotonic() - m0, "code": res.exit_code,
                             "stdout": res.stdout, "stderr": res.stderr}) + "\n")
        fh.flush()
        time.sleep(float(pause))
"""


def start_readers(db, tmp_path):
    script = tmp_path / "reader.py"
    script.write_text(READER)
    stop = tmp_path / "stop"
    procs, outs = [], []
    for i in range(N_READERS):
        out = tmp_path / f"reader{i}.jsonl"
        procs.append(subprocess.Popen([sys.executable, str(script), str(db), READ, str(WAIT_S), str(PAUSE_S),
                                       str(stop), str(out)], stderr=subprocess.PIPE, text=True))
        outs.append(out)
    return procs, outs, stop


def calls_of(outs) -> list[dict]:
    calls = []
    for out in outs:
        if out.exists():
            calls += [json.loads(line) for line in out.read_text().splitlines() if line.endswith("}")]
    return calls


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("soak")
    simulate.simulate(folder / "a", seed=21, n_radars=4, hours=0.15, n_aircraft_concurrent=30)
    simulate.simulate(folder / "b", seed=22, n_radars=4, hours=0.15, n_aircraft_concurrent=30)
    db = folder / "base.duckdb"
    api.ingest(db, [folder / "a" / "plots.parquet"], sites=folder / "a" / "sites.csv")
    api.run(db)
    return folder, db


def test_readers_during_a_run_then_an_ingest(inputs, tmp_path):
    folder, base = inputs
    db = tmp_path / "radalign.duckdb"
    shutil.copy(base, db)
    n0 = query(db, "SELECT count(*) FROM plots")[0][0]
    r = query(db, "SELECT count(*) FROM sites")[0][0]
    procs, outs, stop = start_readers(db, tmp_path)
    t_begin = time.monotonic()
    try:
        # The writers start once every reader is answering.
        deadline = time.monotonic() + DEADLINE_S
        while len({c["start"] for c in calls_of(outs)}) < N_READERS and time.monotonic() < deadline:
            time.sleep(0.1)
        t_run = time.time()
        run = subprocess.run([RADALIGN, "run", "--db", str(db)], capture_output=True, text=True,
                             timeout=DEADLINE_S)
        assert run.returncode == 0, run.stderr
        t_ingest = time.time()
        ing = subprocess.run([RADALIGN, "ingest", "--db", str(db), str(folder / "b" / "plots.parquet"),
                              "--sites", str(folder / "a" / "sites.csv")], capture_output=True, text=True,
                             timeout=DEADLINE_S)
        assert ing.returncode == 0, ing.stderr
        t_after = time.time()
        # A round of answers after both writers are done, then stop.
        while (sum(c["start"] > t_after for c in calls_of(outs)) < N_READERS
               and time.monotonic() < deadline):
            time.sleep(0.1)
    finally:
        stop.touch()
        for p in procs:
            try:
                p.wait(timeout=WAIT_S + MARGIN_S + 10)
            except subprocess.TimeoutExpired:
                p.kill()
    took = time.monotonic() - t_begin
    errors = [p.stderr.read() for p in procs if p.returncode != 0]
    assert not errors, errors

    calls = calls_of(outs)
    stored = int(ing.stdout.strip().splitlines()[-1].split("total: ")[1].split()[0])
    assert stored > 0
    answered, locked = [], 0
    for c in calls:
        assert c["took"] <= WAIT_S + MARGIN_S, c                       # answered or refused within its wait
        if c["code"] == 0:
            n_plots, n_success, n_bias = (int(v) for v in c["stdout"].splitlines()[1].split(","))
            # A whole state only: before or after the run's results, before or after the ingest.
            assert (n_success, n_bias) in ((1, r), (2, 2 * r)), c
            assert n_plots in (n0, n0 + stored), c
            answered.append((c["start"], n_plots, n_success))
        else:
            assert c["code"] == 1 and "locked by another process" in c["stderr"], c
            assert f"within {WAIT_S:.0f} s" in c["stderr"], c
            locked += 1
    assert any(t_run <= t < t_ingest for t, *_ in answered), "no reader was answered while the run went on"
    after = [a for a in answered if a[0] > t_after]
    assert after and all(a[1:] == (n0 + stored, 2) for a in after)

    # Afterwards the store opens (read-write too) and its counts match.
    info = api.info(db)
    assert (info.n_plots, info.n_runs, info.n_successful_runs, info.n_files) == (n0 + stored, 2, 2, 2)
    assert query(db, "SELECT count(*) FROM radar_bias WHERE run_id = 2")[0][0] == r
    assert api.ingest(db, [folder / "b" / "plots.parquet"]).rows_stored == 0      # idempotent, writable
    print(f"soak: {len(calls)} calls, {len(answered)} answered, {locked} told locked, slowest "
          f"{max(c['took'] for c in calls):.1f} s, {took:.0f} s in all")


def test_readers_give_way_to_a_waiting_writer_and_ignore_a_dead_one(inputs, tmp_path):
    from pipeline.errors import StoreBusyError
    from pipeline.store.db import WRITER_WAITING, connect
    db = tmp_path / "radalign.duckdb"
    shutil.copy(inputs[1], db)
    live = tmp_path / f"{db.name}{WRITER_WAITING}{os.getpid()}"        # this process: alive
    live.touch()
    t0 = time.monotonic()
    with pytest.raises(StoreBusyError, match="locked by another process; could not open it for read within 1 s"):
        connect(db, read_only=True, wait_s=1.0)
    assert 1.0 <= time.monotonic() - t0 < 5
    live.unlink()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{db.name}{WRITER_WAITING}{dead.pid}"
    stale.touch()
    connect(db, read_only=True, wait_s=1.0).close()                     # a dead writer's file is ignored
    assert not stale.exists()
