"""One calibration run: fragments, alignment, iterated bias solve, clock offsets.

Entry point: :func:`run` (the computation itself: :mod:`pipeline.calibration`).  Locking: a short write records the run as
``running``; the computation reads through a read-only connection (so ad-hoc
queries and other readers go on); the results and the final status are
written in one short transaction at the end.  A run that fails, is
interrupted or killed leaves earlier runs intact; a killed run's row stays
``running`` until the next run marks it ``incomplete``.
"""
from __future__ import annotations

import importlib
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from pipeline.store import sqlfiles
from pipeline.errors import InputError, Interrupted, RadalignError
from pipeline.settings import RunSettings
from pipeline.store.db import connect, interruptible, transaction, utcnow

if TYPE_CHECKING:
    from pipeline import results
    from pipeline.calibration import ProgressFactory

# The computation (pipeline.calibration: numpy, pyarrow, the estimate modules: a third of a
# second of imports) is imported when first used, so that a run imports it on a thread while
# DuckDB records the run and opens the store (0.07-0.13 s of wall time measured at start-up);
# these names stay importable from here for scripts written against earlier releases.
_CALIBRATION_NAMES = ("calibrate", "measured_network", "StorePlots", "ProgressFactory")


def __getattr__(name: str):
    if name in _CALIBRATION_NAMES:
        from pipeline import calibration
        return getattr(calibration, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _import_calibration_meanwhile() -> None:
    """Start importing pipeline.calibration on a daemon thread (whoever needs it first waits
    for it: Python's import lock); the caller goes on with DuckDB work, which releases the GIL."""
    threading.Thread(target=importlib.import_module, args=("pipeline.calibration",),
                     name="radalign-import", daemon=True).start()


@dataclass
class RunResult:
    run_id: int
    status: str
    output: results.RunOutput | None
    n_plots: int
    summary: str | None = None     # the stored run's biases and clock offsets (results.bias_summary)
    alerts: list | None = None     # pipeline.jobs.alerts.Alert against the previous run (run's ``alerts``)


def _pid_alive(pid) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError):
        return False
    except PermissionError:
        return True
    return True


def _start(db_path, settings: RunSettings, workflow: str | None, input_files: list[str] | None,
           keep_running=()) -> int:
    con = connect(db_path)
    try:
        with transaction(con):
            for run_id, pid in con.execute(sqlfiles.load("run/running")).fetchall():
                if run_id in keep_running:
                    continue
                if not _pid_alive(pid) or pid == os.getpid():
                    con.execute(sqlfiles.load("run/mark_incomplete"), {"run_id": run_id})
                else:
                    # Two runs at once would compare alerts against each other's half-work.
                    raise RadalignError(f"run {run_id} (process {pid}) is still in progress on {db_path}; "
                                        f"wait for it to finish")
            run_id = con.execute("SELECT nextval('run_id_seq')").fetchall()[0][0]
            con.execute(sqlfiles.load("run/insert"), {
                "run_id": run_id, "started_at": utcnow(), "time_from": settings.time_from,
                "time_to": settings.time_to, "workflow": workflow,
                "settings_json": json.dumps(settings.to_dict()), "reference": settings.reference,
                "input_files_json": json.dumps(input_files or []), "pid": os.getpid()})
        # The row is committed (in the WAL); folding it into the file at close would
        # cost a checkpoint's writes and syncs for one row: the run's final write does it.
        con.execute("PRAGMA disable_checkpoint_on_shutdown")
        return run_id
    finally:
        con.close()


# A reader holding the file (a long interactive session) delays the final write;
# the run waits for it rather than throw away its computation.
FINISH_WAIT_S = 900.0
# The results' COMMIT checkpoints at once: DuckDB then writes the rows into the file and skips
# the WAL (auto_checkpoint_skip_wal_threshold), where below the default 16 MiB (24 h: 11 MB
# of rows beside the row groups written at insert) it wrote the WAL and folded it into the
# file at close, serialising the rows twice (commit and close 0.08-0.1 CPU s less on 24 h).
FINISH_CONFIG = {"checkpoint_threshold": "1MB"}
# DuckDB threads for the result tables of a row group or more (results.insert_result_tables):
# their full row groups are then compressed on two threads while they are inserted instead of
# on one at COMMIT (24 h: the final write's CPU the same, its longest thread 0.73 -> 0.45 s).
FINISH_INSERT_THREADS = 2


def _finish(db_path, run_id: int, status: str, message: str | None, output=None, stats=None,
            tables=None, warnings=None, summary: bool = False, alerts=None,
            log: Callable[[str], None] = lambda s: None) -> tuple[str | None, list | None]:
    """Record the run's final status, message, counts and warnings (and its results, if any).

    ``tables``/``warnings``: results computed elsewhere (a backfill's worker) instead of ``output``
    (whose tables are made before the file is opened for writing).  ``summary``: also return
    :func:`pipeline.results.bias_summary` of the stored run, read on this connection after the
    commit (one opening of the file fewer).  ``alerts``: thresholds
    (:class:`pipeline.jobs.alerts.Thresholds`) to compare the run with the previous one on this
    connection too, in a transaction of its own.  Returns (summary, alerts), None where not asked.
    """
    from pipeline import results
    if output is not None:
        warnings = output.warnings
        # Made before the file is opened for writing: the write lock is held for the inserts only.
        tables = results.result_tables(run_id, output)
    # One thread but for the large tables' inserts: DuckDB's parallel scan of a small Arrow table
    # costs more CPU than a serial one and saves no wall time (6 h: 0.09 against 0.13 CPU s).
    con = connect(db_path, wait_s=FINISH_WAIT_S, config={"threads": 1, **FINISH_CONFIG})
    try:
        with transaction(con):
            if tables is not None:
                results.insert_result_tables(con, tables, threads=FINISH_INSERT_THREADS)
            stats = stats or {}
            con.execute(sqlfiles.load("run/finish"), {
                "finished_at": utcnow(), "status": status, "message": message, "run_id": run_id,
                "warnings": json.dumps(warnings) if warnings else None,
                **{k: stats.get(k) for k in ("n_plots", "n_fragments", "n_fragments_used",
                                             "n_iterations", "converged")}})
        text = results.bias_summary(db_path, run_id, con) if summary else None
        found = None
        if alerts is not None:
            from pipeline.jobs import alerts as alerts_mod
            found = alerts_mod.check_run(db_path, run_id, alerts, log=log, con=con)
        return text, found
    finally:
        con.close()


def start_run(db_path, settings: RunSettings, *, workflow: str | None = None,
              input_files: list[str] | None = None, keep_running=()) -> int:
    """Record a new run as ``running`` (the first transaction of :func:`run`); its run_id.

    ``keep_running``: run ids this process has in progress itself (a backfill's
    other days), left running instead of being marked incomplete.
    """
    return _start(db_path, settings, workflow, input_files, keep_running)


def finish_run(db_path, run_id: int, status: str, message: str | None = None, *,
               tables: dict | None = None, stats: dict | None = None,
               warnings: list[str] | None = None) -> None:
    """Record a run's result tables (:func:`pipeline.results.result_tables`, with
    this run_id), warnings and final status in one transaction, as :func:`run` does."""
    _finish(db_path, run_id, status, message, stats=stats, tables=tables, warnings=warnings)


def run(db_path: str | Path, settings: RunSettings, *, workflow: str | None = None,
        input_files: list[str] | None = None, log: Callable[[str], None] = lambda s: None,
        progress: ProgressFactory | None = None, source=None, alerts=None) -> RunResult:
    """Run the whole pipeline on the store and record the results under a new run_id.

    ``alerts``: :class:`pipeline.jobs.alerts.Thresholds` to compare a successful run with
    the previous one (stored in ``alerts``, returned in ``RunResult.alerts``), on the run's
    last connection to the file.

    ``source``: plots from elsewhere than the store (a pooled run's days on
    Dask, :mod:`pipeline.jobs.pool`): a context-manager factory
    ``source(log)`` yielding ``(network, plots)`` for :func:`pipeline.calibration.calibrate`.
    """
    settings.validate()
    if not Path(db_path).exists():
        raise InputError(f"database {db_path} does not exist (run `radalign ingest` first)")
    _import_calibration_meanwhile()
    run_id = _start(db_path, settings, workflow, input_files)
    log(f"run {run_id} started")
    try:
        if source is not None:
            from pipeline import calibration
            with source(log) as (network, plots):
                output = calibration.calibrate(None, network, settings, log, progress, plots=plots)
        else:
            con = connect(db_path, read_only=True, memory_limit=settings.memory_limit,
                          temp_directory=settings.temp_directory)
            try:
                with interruptible(con):
                    from pipeline import calibration          # waits for the thread's import
                    output = calibration.calibrate(con, calibration.measured_network(con, settings), settings,
                                                   log, progress)
            finally:
                con.close()
    except KeyboardInterrupt:
        _finish(db_path, run_id, "interrupted", "interrupted by the user (Ctrl-C)")
        raise Interrupted(f"run {run_id} interrupted; stored data is intact") from None
    except RadalignError as exc:
        _finish(db_path, run_id, "failed", str(exc))
        raise
    except Exception as exc:
        _finish(db_path, run_id, "failed", f"{type(exc).__name__}: {exc}")
        raise RadalignError(f"run {run_id} failed: {type(exc).__name__}: {exc}") from exc
    al = output.alignment
    stats = {"n_plots": al.n_plots, "n_fragments": al.n_fragments,
             "n_fragments_used": int(al.f_used.sum()), "n_iterations": len(output.iterations),
             "converged": output.converged}
    summary, found = _finish(db_path, run_id, "success",
                             None if output.converged else "did not converge within max_iterations", output,
                             stats, summary=True, alerts=alerts, log=log)
    log(f"run {run_id} finished")
    return RunResult(run_id, "success", output, al.n_plots, summary, found)
