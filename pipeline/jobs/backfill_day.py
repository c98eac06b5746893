"""One day of a backfill, as a Dask worker computes it: plots in, result tables out.

Entry point: :func:`compute_day`.  The worker never touches the client's
store.  It ingests the day's Parquet files into a DuckDB file of its own in a
temporary folder on the worker (the ingest stage takes a database path, and
going through it validates and converts the plots exactly as ``radalign
ingest`` does), calibrates on a read-only connection to it with the same code
as ``radalign run`` and returns the result tables as Arrow (picklable).  The
folder is deleted when the day is done, failed or not.
"""
from __future__ import annotations

import ctypes
import functools
import glob
import os
import socket
import tempfile
import time
from pathlib import Path

from pipeline.errors import InputError, RadalignError

# run_id of the tables a worker returns; the client puts the real one in.
PLACEHOLDER_RUN_ID = 0
# glibc's mallopt parameters (malloc.h) and the values a worker's day wants: blocks up
# to 32 MiB (glibc's largest mmap threshold on 64 bits; a plot block's arrays are
# 256 kB) from the heap, and the heap's top kept up to 128 MiB.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD_BYTES = 32 * 2 ** 20
TRIM_THRESHOLD_BYTES = 128 * 2 ** 20


def compute_day(files: list[str], sites: list, settings) -> dict:
    """Calibrate one day's plots; a dict with ``status`` "success" or "failed".

    ``sites``: the store's :class:`pipeline.store.sites.Site` rows (all of
    them, so the network is the one a run on the store would see);
    ``settings``: the day's :class:`RunSettings` (its window is the day).
    A failure is returned, not raised, with the message ``radalign run`` would
    record, so that the client records it and the other days go on.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    tune_malloc()
    out = {"status": "failed", "message": None, "tables": None, "stats": None, "warnings": None,
           "host": socket.gethostname(), "compute_s": None, "cpu_s": None, "phases_s": {}}
    try:
        out.update(_calibrate_files(files, sites, settings, out["phases_s"]))
        out["status"] = "success"
    except RadalignError as exc:
        out["message"] = str(exc)
    except Exception as exc:        # anything else is recorded as run() records it
        out["message"] = f"{type(exc).__name__}: {exc}"
    # Wall and process CPU seconds (all threads), so that a day on a worker can be
    # compared with the same day computed elsewhere (benchmarks/bench_backfill.py).
    out["compute_s"], out["cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    return out


def worker_threads() -> int | None:
    """The cores this process may use, as its launcher said (OMP_NUM_THREADS), else None.

    A Dask nanny sets OMP_NUM_THREADS before it starts a worker process (one
    per worker thread by default, the worker's share of the cores in
    :func:`pipeline.jobs.backfill.dask_client`'s local cluster); DuckDB's own
    default is every core of the machine, which with several workers on one
    machine oversubscribes it.
    """
    try:
        n = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        return None
    return n if n >= 1 else None


@functools.cache                # once per process: mallopt sets the process's own allocator
def tune_malloc() -> bool:
    """Give glibc's malloc large-block thresholds back where the launcher fixed small ones.

    Dask's nanny starts every worker process with MALLOC_TRIM_THRESHOLD_=65536
    (also ``dask worker`` started by hand), which turns off glibc's dynamic
    mmap threshold: every numpy temporary above 128 kB is then mapped and
    unmapped again, page faults each time.  A 6-hour run in such a process
    took 1.8x the CPU seconds (ten times the system time).  Only when one of
    glibc's thresholds is fixed by the environment (else glibc's own dynamic
    thresholds already do this), once per process; True when done.
    """
    if not any(k in os.environ for k in ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_")):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt        # the process's own C library
    except (OSError, AttributeError):              # not glibc: nothing to give back
        return False
    return mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1 and mallopt(_M_TRIM_THRESHOLD,
                                                                               TRIM_THRESHOLD_BYTES) == 1


class _Phase:
    """Wall seconds of a step, added to ``phases[name]``."""

    def __init__(self, phases: dict, name: str):
        self.phases, self.name = phases, name

    def __enter__(self):
        self.t = time.perf_counter()

    def __exit__(self, *exc):
        self.phases[self.name] = self.phases.get(self.name, 0.0) + time.perf_counter() - self.t


def _calibrate_files(files: list[str], sites: list, settings, phases: dict) -> dict:
    with _Phase(phases, "imports"):
        from pipeline import results
        from pipeline.calibration import calibrate, measured_network
        from pipeline.store import ingest, sqlfiles
        from pipeline.store.db import connect
        from pipeline.store.sites import store_sites

    if not files:
        raise InputError("no plot files for this day")
    if len(sites) < 2:
        raise InputError("fewer than two radar sites are stored")
    threads = worker_threads()
    with tempfile.TemporaryDirectory(prefix="radalign-backfill-") as folder:
        db = Path(folder) / "day.duckdb"
        with _Phase(phases, "ingest"):
            con = connect(db)
            try:
                store_sites(con, sites, Path("sites of the client's store"))
            finally:
                con.close()
            # The paths are files, not patterns: escape any glob characters in them.
            ingest.ingest(db, [glob.escape(f) for f in files])
        with _Phase(phases, "calibrate"):
            con = connect(db, read_only=True, memory_limit=settings.memory_limit,
                          temp_directory=settings.temp_directory)
            try:
                if threads is not None:
                    con.execute(sqlfiles.load("jobs/worker_threads"), {"threads": threads})
                output = calibrate(con, measured_network(con, settings), settings)
            finally:
                con.close()
    al = output.alignment
    with _Phase(phases, "tables"):
        tables = results.result_tables(PLACEHOLDER_RUN_ID, output)
    return {
        "message": None if output.converged else "did not converge within max_iterations",
        "tables": tables,
        "warnings": list(output.warnings),
        "stats": {"n_plots": al.n_plots, "n_fragments": al.n_fragments,
                  "n_fragments_used": int(al.f_used.sum()), "n_iterations": len(output.iterations),
                  "converged": output.converged},
    }
