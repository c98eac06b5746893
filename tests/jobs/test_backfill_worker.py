"""A backfill worker's process: its environment from the local cluster and its DuckDB threads.

Dask's nanny starts worker processes with MALLOC_TRIM_THRESHOLD_=65536 by
default, which turns off glibc's dynamic mmap threshold: every large numpy
temporary is then mapped and unmapped again (page faults per array), and a
day costs more CPU on a worker than in the client's process.  The local
cluster unsets it and gives each worker its share of the cores.
"""
from __future__ import annotations

import os

import duckdb

from pipeline.jobs import backfill as bf
from pipeline.jobs import backfill_day
from pipeline.store import sqlfiles


def _environment() -> dict:
    import os as os_
    return {k: os_.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}


def test_local_workers_get_their_share_of_cores_and_glibc_s_own_malloc_trimming():
    with bf.dask_client(None, 1, True, lambda s: None) as client:
        seen = client.run(_environment)
    share = str(os.cpu_count() or 1)
    assert len(seen) == 1
    for env in seen.values():
        assert env == {"MALLOC_TRIM_THRESHOLD_": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
                       "OMP_NUM_THREADS": share, "OPENBLAS_NUM_THREADS": share}


def test_worker_threads_follow_the_launcher_s_omp_setting(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert backfill_day.worker_threads() == 3
    for bad in ("", "zero", "0"):
        monkeypatch.setenv("OMP_NUM_THREADS", bad)
        assert backfill_day.worker_threads() is None
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert backfill_day.worker_threads() is None
    con = duckdb.connect()
    con.execute(sqlfiles.load("jobs/worker_threads"), {"threads": 1})
    assert con.execute("SELECT current_setting('threads')").fetchall()[0][0] == 1


def test_a_day_reports_its_cpu_and_steps(tmp_path):
    """A failing day (no files) still reports its seconds; the steps are named."""
    res = backfill_day.compute_day([], [], None)
    assert res["status"] == "failed" and "no plot files" in res["message"]
    assert res["cpu_s"] >= 0.0 and res["compute_s"] >= 0.0
    assert set(res["phases_s"]) <= {"imports", "ingest", "calibrate", "tables"}
