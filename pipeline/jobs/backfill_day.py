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

import glob
import socket
import tempfile
import time
from pathlib import Path

from pipeline.errors import InputError, RadalignError

# run_id of the tables a worker returns; the client puts the real one in.
PLACEHOLDER_RUN_ID = 0


def compute_day(files: list[str], sites: list, settings) -> dict:
    """Calibrate one day's plots; a dict with ``status`` "success" or "failed".

    ``sites``: the store's :class:`pipeline.store.sites.Site` rows (all of
    them, so the network is the one a run on the store would see);
    ``settings``: the day's :class:`RunSettings` (its window is the day).
    A failure is returned, not raised, with the message ``radalign run`` would
    record, so that the client records it and the other days go on.
    """
    t0 = time.perf_counter()
    out = {"status": "failed", "message": None, "tables": None, "stats": None, "warnings": None,
           "host": socket.gethostname(), "compute_s": None}
    try:
        out.update(_calibrate_files(files, sites, settings))
        out["status"] = "success"
    except RadalignError as exc:
        out["message"] = str(exc)
    except Exception as exc:        # anything else is recorded as run() records it
        out["message"] = f"{type(exc).__name__}: {exc}"
    out["compute_s"] = time.perf_counter() - t0
    return out


def _calibrate_files(files: list[str], sites: list, settings) -> dict:
    from pipeline import results
    from pipeline.estimate.model import Network
    from pipeline.run import calibrate
    from pipeline.store import ingest
    from pipeline.store.db import connect
    from pipeline.store.sites import load_sites, store_sites

    if not files:
        raise InputError("no plot files for this day")
    if len(sites) < 2:
        raise InputError("fewer than two radar sites are stored")
    with tempfile.TemporaryDirectory(prefix="radalign-backfill-") as folder:
        db = Path(folder) / "day.duckdb"
        con = connect(db)
        try:
            store_sites(con, sites, Path("sites of the client's store"))
        finally:
            con.close()
        # The paths are files, not patterns: escape any glob characters in them.
        ingest.ingest(db, [glob.escape(f) for f in files])
        con = connect(db, read_only=True, memory_limit=settings.memory_limit,
                      temp_directory=settings.temp_directory)
        try:
            output = calibrate(con, Network(load_sites(con)), settings)
        finally:
            con.close()
    al = output.alignment
    return {
        "message": None if output.converged else "did not converge within max_iterations",
        "tables": results.result_tables(PLACEHOLDER_RUN_ID, output),
        "warnings": list(output.warnings),
        "stats": {"n_plots": al.n_plots, "n_fragments": al.n_fragments,
                  "n_fragments_used": int(al.f_used.sum()), "n_iterations": len(output.iterations),
                  "converged": output.converged},
    }
