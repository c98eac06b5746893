"""Backfill: one run per day of a date-partitioned archive, the days computed on Dask.

Entry point: :func:`backfill`.  The client (this process) is the store's only
writer.  For each day it records a run as ``running`` (``runs.workflow`` is
``'backfill'``, ``time_from``/``time_to`` the day), sends the day's Parquet
files to a Dask worker (:func:`pipeline.jobs.backfill_day.compute_day`),
and writes the result tables the worker returns with the final status in one
transaction, the same two transactions as ``radalign run``.  At most as many
days are in flight as the cluster has worker threads, so a ``running`` row is
a day being computed.

A day that fails is recorded as a failed run with its message and the others
go on.  A day with a successful backfill run of the same settings on the same
files is skipped unless ``force``.  Ctrl-C cancels the cluster's tasks and
marks the runs in flight ``interrupted``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa

from pipeline import run as run_mod
from pipeline.errors import InputError, Interrupted, RadalignError
from pipeline.jobs.backfill_archive import files_by_day
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles
from pipeline.store.db import connect

WORKFLOW = "backfill"          # runs.workflow of every backfilled day
CONNECT_TIMEOUT_S = 30.0


@dataclass
class DayResult:
    day: dt.date
    status: str                 # success, failed, skipped, interrupted
    run_id: int | None = None
    message: str | None = None
    n_plots: int | None = None
    compute_s: float | None = None     # wall s of the day's task on its worker
    cpu_s: float | None = None         # process CPU s (all threads) of that task
    phases_s: dict = field(default_factory=dict)   # wall s of its steps (imports, ingest, calibrate, tables)


@dataclass
class BackfillSummary:
    days: list[DayResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def failed(self) -> list[DayResult]:
        return [d for d in self.days if d.status not in ("success", "skipped")]

    @property
    def ok(self) -> bool:
        return not self.failed


def day_range(date_from: dt.date, date_to: dt.date) -> list[dt.date]:
    """The days of [date_from, date_to): ``--to`` is exclusive, as in ``radalign run``."""
    if date_from >= date_to:
        raise InputError(f"--from {date_from} is not before --to {date_to} (--to is exclusive: "
                         f"--from 2026-01-15 --to 2026-01-16 is one day)")
    return [date_from + dt.timedelta(days=k) for k in range((date_to - date_from).days)]


def day_settings(base: RunSettings, day: dt.date) -> RunSettings:
    start = dt.datetime(day.year, day.month, day.day)
    return dataclasses.replace(base, time_from=start, time_to=start + dt.timedelta(days=1)).validate()


def backfill(db_path: str | Path, date_from: dt.date, date_to: dt.date, plots: str,
             sites_path: str | Path | None = None, *, scheduler: str | None = None,
             n_workers: int | None = None, force: bool = False, settings: RunSettings | None = None,
             processes: bool = True, log: Callable[[str], None] = lambda s: None,
             progress: Callable[[str, int, str], Callable[[int], None]] | None = None) -> BackfillSummary:
    """One run per day of [date_from, date_to) on the plots matching ``plots``.

    ``progress(label, total, unit)`` (a :class:`pipeline.progress.Progress`)
    returns a callback advanced by one per day done, skipped or failed.

    ``scheduler``: address of a running Dask scheduler (tcp://HOST:PORT);
    otherwise a LocalCluster of ``n_workers`` worker processes (threads if not
    ``processes``) is started and stopped here.
    """
    t0 = time.perf_counter()
    check_cluster_options(db_path, sites_path, scheduler, n_workers)
    days = day_range(date_from, date_to)
    files = files_by_day(plots)
    base = (settings or RunSettings()).validate()
    sites = client_sites(db_path, sites_path)
    todo = {d: day_settings(base, d) for d in days}
    summary = BackfillSummary()
    done = {} if force else _done_days(db_path, todo, files)
    for d, run_id in done.items():
        summary.days.append(DayResult(d, "skipped", run_id, "done by an earlier backfill run"))
        log(f"{d}: skipped (run {run_id} did it with the same settings and files; --force redoes it)")
    pending = [d for d in days if d not in done]
    advance = progress("backfill", len(days), "days") if progress else (lambda n: None)
    advance(len(done))
    if pending:
        # No more local workers than days to compute: each costs a process start.
        n_local = min(n_workers or os.cpu_count() or 1, len(pending))
        with dask_client(scheduler, n_local, processes, log) as client:
            driver = _Driver(db_path, client, sites, todo, files, summary, log, advance)
            driver.run(pending)
    summary.days.sort(key=lambda r: r.day)
    summary.wall_s = time.perf_counter() - t0
    return summary


def check_cluster_options(db_path, sites_path, scheduler: str | None, n_workers: int | None) -> None:
    """The options of a job on Dask (backfill, pooled run) that cannot work together: InputError."""
    if scheduler and n_workers:
        raise InputError("give --scheduler or --workers, not both (the workers of a scheduler are its own)")
    if n_workers is not None and n_workers < 1:
        raise InputError(f"--workers must be >= 1, got {n_workers}")
    if sites_path is None and not Path(db_path).exists():
        raise InputError(f"database {db_path} does not exist: give --sites SITES to create it")


def client_sites(db_path, sites_path) -> list:
    """Store the sites file's radars (as ingest does) and return every stored site."""
    from pipeline.store.sites import load_sites, read_sites, store_sites
    rows = read_sites(Path(sites_path)) if sites_path else None
    con = connect(db_path)
    try:
        if rows is not None:
            store_sites(con, rows, Path(sites_path))
        stored = load_sites(con)
    finally:
        con.close()
    if len(stored) < 2:
        raise InputError("fewer than two radar sites are stored: give --sites SITES")
    return stored


def _input_files(files: dict, day: dt.date) -> list[str]:
    return [str(p) for p in files.get(day, [])]


def _done_days(db_path, todo: dict, files: dict) -> dict[dt.date, int]:
    con = connect(db_path, read_only=True)
    try:
        out = {}
        for day, s in todo.items():
            # The same text run.start_run stores, so that equality means the same settings and files.
            run_id = con.execute(sqlfiles.load("jobs/backfill_done"), {
                "workflow": WORKFLOW, "time_from": s.time_from, "time_to": s.time_to,
                "settings_json": json.dumps(s.to_dict()),
                "input_files_json": json.dumps(_input_files(files, day))}).fetchall()[0][0]
            if run_id is not None:
                out[day] = run_id
        return out
    finally:
        con.close()


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_workers: int, processes: bool, log, purpose: str = "backfill"):
    """A Dask client: of the scheduler at ``scheduler``, or of a LocalCluster started here."""
    import dask
    from distributed import Client, LocalCluster
    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise RadalignError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from exc
            log(f"{purpose} on the Dask scheduler {scheduler} ({_threads(client)} worker threads)")
        else:
            # Loopback only (threads talk in-process), and the scheduler's HTTP server on a
            # free loopback port: a local cluster serves nobody else.  Dask's own
            # warnings (e.g. on cancelled tasks) would drown the day lines.
            where = {"host": "127.0.0.1"} if processes else {}
            with dask.config.set(_blas_threads(n_workers)):
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=processes,
                                       dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR, **where)
            client = Client(cluster, set_as_default=False)
            log(f"{purpose} on a local Dask cluster of {n_workers} worker{'s' * (n_workers > 1)}")
    except BaseException:
        if cluster is not None:
            cluster.close()
        raise
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _blas_threads(n_workers: int) -> dict:
    """Dask config of the local worker processes' environment: their share of the cores, glibc's malloc.

    Dask starts worker processes with one BLAS thread each (right for one
    worker per core); with fewer workers than cores the solver's matrix
    products would leave cores idle.  The same share is the worker's DuckDB
    threads (:func:`pipeline.jobs.backfill_day.worker_threads`).  Dask also
    sets MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's dynamic mmap
    threshold: every numpy temporary above 128 kB (a plot block's arrays)
    is then mapped and unmapped again, page faults each time; unset (None),
    a day on a worker costs the CPU it costs in the client's process.
    """
    share = str(max(1, (os.cpu_count() or 1) // max(n_workers, 1)))
    env = {f"distributed.nanny.pre-spawn-environ.{name}": share
           for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    env["distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"] = None
    return env


def _threads(client) -> int:
    return sum(client.nthreads().values())


def with_run_id(tables: dict[str, pa.Table], run_id: int) -> dict[str, pa.Table]:
    """The worker's tables with their run_id column set to the run recorded for them."""
    out = {}
    for name, t in tables.items():
        i = t.schema.get_field_index("run_id")
        out[name] = t.set_column(i, "run_id", pa.array(np.full(t.num_rows, run_id, np.int32)))
    return out


class _Driver:
    """Keeps the cluster's worker threads busy with days and records each day as it ends."""

    def __init__(self, db_path, client, sites, todo, files, summary, log, advance):
        self.db_path, self.client, self.sites = db_path, client, sites
        self.todo, self.files, self.summary, self.log, self.advance = todo, files, summary, log, advance
        self.in_flight: dict = {}            # future -> (day, run_id)

    def run(self, pending: list[dt.date]) -> None:
        from distributed import as_completed
        queue = list(pending)
        done = as_completed(loop=self.client.loop)
        try:
            self._fill(queue, done)
            for fut in done:
                # The day stays in in_flight until recorded: stopped while its
                # results are written, it is still to be marked.
                self._fill(queue, done, finished=1)     # keep the workers busy meanwhile
                self._record(fut, *self.in_flight[fut])
                del self.in_flight[fut]
        except KeyboardInterrupt:
            self._abandon("interrupted", "interrupted by the user (Ctrl-C)")
            raise Interrupted(f"backfill interrupted; runs of the days in progress marked interrupted, "
                              f"{sum(d.status == 'success' for d in self.summary.days)} days recorded") from None
        except BaseException as exc:
            self._abandon("failed", f"the backfill stopped: {type(exc).__name__}: {exc}")
            raise

    def _fill(self, queue: list, done, finished: int = 0) -> None:
        """Submit days until every worker thread has one (``finished``: in_flight days already done)."""
        from pipeline.jobs.backfill_day import compute_day
        while queue and len(self.in_flight) - finished < max(_threads(self.client), 1):
            day = queue.pop(0)
            s = self.todo[day]
            inputs = _input_files(self.files, day)
            run_id = run_mod.start_run(self.db_path, s, workflow=WORKFLOW, input_files=inputs,
                                       keep_running={r for _, r in self.in_flight.values()})
            fut = self.client.submit(compute_day, inputs, self.sites, s, pure=False,
                                     key=f"radalign-backfill-{day.isoformat()}-run{run_id}")
            self.in_flight[fut] = (day, run_id)
            done.add(fut)

    def _record(self, fut, day: dt.date, run_id: int) -> None:
        try:
            res = fut.result()
        except Exception as exc:            # the worker died (killed, out of memory, lost)
            res = {"status": "failed", "message": f"the Dask task failed: {type(exc).__name__}: {exc}",
                   "tables": None, "stats": None, "compute_s": None}
        tables = with_run_id(res["tables"], run_id) if res["tables"] is not None else None
        run_mod.finish_run(self.db_path, run_id, res["status"], res["message"], tables=tables,
                           stats=res["stats"], warnings=res.get("warnings"))
        n_plots = (res["stats"] or {}).get("n_plots")
        self.summary.days.append(DayResult(day, res["status"], run_id, res["message"], n_plots,
                                           res["compute_s"], res.get("cpu_s"), res.get("phases_s") or {}))
        took = f", {res['compute_s']:.1f} s on {res.get('host')}" if res["compute_s"] is not None else ""
        what = f"{n_plots:,} plots" if n_plots is not None else res["message"]
        self.log(f"{day}: run {run_id} {res['status']} ({what}{took})")
        self.advance(1)

    def _abandon(self, status: str, message: str) -> None:
        """Cancel the tasks in flight and mark their runs ``status`` where still running (best effort)."""
        from pipeline.store.db import transaction, utcnow
        with contextlib.suppress(Exception):
            self.client.cancel(list(self.in_flight))
        days = list(self.in_flight.values())
        self.in_flight.clear()
        recorded = {r.run_id for r in self.summary.days}
        with contextlib.suppress(Exception):
            con = connect(self.db_path, wait_s=run_mod.FINISH_WAIT_S)
            try:
                with transaction(con):
                    for _, run_id in days:
                        con.execute(sqlfiles.load("jobs/backfill_abandon"), {
                            "finished_at": utcnow(), "status": status, "message": message, "run_id": run_id})
            finally:
                con.close()
        for day, run_id in days:
            if run_id not in recorded:
                self.summary.days.append(DayResult(day, status, run_id, message))
