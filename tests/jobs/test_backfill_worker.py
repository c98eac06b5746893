"""A backfill worker's process: its environment from the local cluster and its DuckDB threads.

Dask's nanny starts worker processes with MALLOC_TRIM_THRESHOLD_=65536 by
default, which turns off glibc's dynamic mmap threshold: every large numpy
temporary is then mapped and unmapped again (page faults per array), and a
day costs more CPU on a worker than in the client's process.  The local
cluster unsets it and gives each worker its share of the cores.
"""
from __future__ import annotations

import os
import subprocess
import sys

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


_FAULTS = """
import resource, sys
import numpy as np
from pipeline.jobs import backfill_day
tuned = backfill_day.tune_malloc() if sys.argv[1] == "tune" else None
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(300):
    a = np.ones(131072)            # 1 MB, as a plot block's temporaries
    a += 1.0
    del a
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str, env: dict) -> tuple[str, int]:
    """(tune_malloc's answer, minor page faults of 300 1-MB arrays) in a fresh process with ``env``."""
    run = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, timeout=120,
                         env=env, check=True)
    tuned, faults = run.stdout.split()
    return tuned, int(faults)


def test_a_worker_with_dask_s_malloc_setting_stops_faulting_on_every_array():
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    dask_env = {**clean, "MALLOC_TRIM_THRESHOLD_": "65536"}
    _, untuned = _faults("plain", dask_env)
    tuned, faults = _faults("tune", dask_env)
    assert tuned == "True"
    # 300 arrays of 256 pages: mapped afresh each time without the tuning, reused with it.
    assert untuned > 300 * 200
    assert faults < 300 * 10
    # glibc's dynamic thresholds (no MALLOC_ variable): nothing to do.
    assert _faults("tune", clean)[0] == "False"
