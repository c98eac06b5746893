"""radalign from Python (a notebook, a script): the functions the `radalign` commands call.

    from pipeline import api
    api.ingest("radalign.duckdb", ["archive/*.parquet"], sites="sites.csv")
    res = api.run("radalign.duckdb", estimator="robust")
    tables = api.results("radalign.duckdb", res.run_id)      # {name: pyarrow.Table}
    tables["radar_bias"].to_pandas()

Each command of the CLI parses its options and calls one function here, so a
notebook gets what the command line gets.  Errors are the exception types of
:mod:`pipeline.errors`: :class:`~pipeline.errors.InputError` (bad input or
usage: the CLI's exit code 2) and :class:`~pipeline.errors.RadalignError` (the
work failed: exit code 1); Ctrl-C raises ``KeyboardInterrupt`` or
:class:`~pipeline.errors.Interrupted`.  Heavy modules are imported when a
function is called, not with this module.
"""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable

from pipeline.errors import InputError, Interrupted, RadalignError, StoreBusyError
from pipeline.store.db import DEFAULT_DB

if TYPE_CHECKING:
    import pyarrow as pa          # annotations only: a run's process imports pyarrow on a thread

__all__ = ["ingest", "run", "results", "export", "history", "sql", "write_sql", "info", "RunResult",
           "InputError", "RadalignError", "StoreBusyError", "Interrupted", "DEFAULT_DB"]


@dataclass
class RunResult:
    """A finished run (a failed run raises instead)."""

    db_path: str
    run_id: int
    status: str                                   # "success"
    alerts: list[str] = field(default_factory=list)     # alert messages against the previous run
    fail_on_alert: bool = False                   # whether the job asks a scheduler to fail on them
    settings: object = None                       # the RunSettings used
    exported: list[Path] = field(default_factory=list)  # files of a workflow's [outputs] export_dir
    report: Path | None = None                    # a workflow's [outputs] report
    summary: str | None = None                    # the biases and clock offsets as text (what `radalign run` prints)

    def tables(self) -> dict[str, pa.Table]:
        """This run's result tables (see :func:`results`)."""
        return results(self.db_path, self.run_id)


def ingest(db: str | Path, paths: str | Path | Iterable[str | Path], sites: str | Path | None = None, *,
           date: dt.date | str | None = None, update_sites: bool = False,
           on_file: Callable | None = None):
    """Load plot archives (Parquet, CSV, ASTERIX; globs allowed) and the radar sites into ``db``.

    Idempotent per file content.  Returns an ``IngestSummary`` (``rows_stored``,
    ``rows_rejected``, ``reasons``, ``files``); ``on_file(FileResult)`` is called
    as each file is done.  ``date`` (YYYY-MM-DD) dates ASTERIX recordings whose
    framing carries none.
    """
    from pipeline.store import ingest as ingest_mod
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if isinstance(date, str):
        from pipeline.settings import parse_time
        date = parse_time(date, "date").date()
    return ingest_mod.ingest(db, [str(p) for p in paths], sites, date=date, update_sites=update_sites,
                             on_file=on_file)


def run(db: str | Path | None = None, *, workflow: str | Path | None = None,
        date: dt.date | str | None = None, fail_on_alert: bool | None = None,
        log: Callable[[str], None] | None = None, progress=None, **settings) -> RunResult:
    """One calibration run on ``db``: fragments, alignment, iterated bias solve, clock offsets.

    ``settings`` are run settings (``pipeline.settings.RunSettings`` keys, e.g.
    ``estimator="paper"``, ``time_reference="R03"``, ``time_from="2026-01-15T06:00"``);
    an unknown key or bad value is an InputError naming it.  With ``workflow``
    (a job file) its inputs are ingested first, its settings used and its
    outputs written; ``db``, ``date`` and ``settings`` win over the file.
    ``db=None`` means the workflow's database, else radalign.duckdb.
    """
    from pipeline.jobs import workflow as wf
    outcome = wf.run_job(workflow, db=db, date=date, overrides=settings, log=log or (lambda s: None),
                         progress=progress, fail_on_alert=fail_on_alert)
    return RunResult(outcome.db_path, outcome.run_id, "success", list(outcome.alerts), outcome.fail_on_alert,
                     outcome.settings, list(outcome.exported), outcome.report, outcome.summary)


def results(db: str | Path = DEFAULT_DB, run_id: int | None = None) -> dict[str, pa.Table]:
    """The result tables of a run (default: the latest successful one) as pyarrow Tables.

    Keys: radar_bias, radar_noise, radar_time_offset, pair_time_offset,
    fragment, fragment_radar, alignment_pair, run_iterations, height_model,
    aircraft_range_offset, adsb_residual, alerts; the same rows ``radalign
    export`` writes.  ``.to_pandas()`` gives a DataFrame.
    """
    from pipeline.jobs import export as export_mod
    return export_mod.read_run(db, run_id)[1]


def export(db: str | Path, out: str | Path, run_id: int | None = None, *, format: str = "parquet",
           on_warning: Callable | None = None, cat063_sac: int | None = None,
           cat063_sic: int | None = None) -> list[Path]:
    """Write a run's result tables as ``out/run<ID>_<table>.parquet`` (and the biases as CSV);
    with ``format="cat063"``, its biases as ASTERIX CAT063 ``out/run<ID>_cat063.ast``
    (``on_warning(text)`` for each radar left out or value clamped)."""
    from pipeline.jobs import export as export_mod
    return export_mod.export_run(db, Path(out), run_id, format=format, on_warning=on_warning,
                                 cat063_sac=cat063_sac, cat063_sic=cat063_sic)


def history(db: str | Path = DEFAULT_DB, radar: str | None = None) -> pa.Table:
    """Each radar's biases and clock offset run by run, with the change since its previous run."""
    from pipeline.jobs import history as history_mod
    return history_mod.bias_history(db, radar)


def sql(db: str | Path, query: str, *, wait_s: float = 10.0) -> pa.Table:
    """One read-only statement (SELECT, DESCRIBE, ...; as ``radalign sql``) as a pyarrow Table."""
    from pipeline.store import query as query_mod
    return query_mod.read_query(db, query, wait_s=wait_s)


def write_sql(db: str | Path, query: str, out, *, format: str = "csv", limit: int = 1000,
              wait_s: float = 10.0) -> int:
    """Stream one read-only statement's result to ``out`` (a binary file) as csv, json or table.

    Bounded memory whatever the result's size (the table format keeps
    ``limit`` rows and counts the rest).  Returns the number of rows.
    """
    from pipeline.store import query as query_mod
    return query_mod.write_query(db, query, out, fmt=format, limit=limit, wait_s=wait_s)


def info(db: str | Path = DEFAULT_DB):
    """Schema version, storage format, counts and latest run of a store (a ``StoreInfo``)."""
    from pipeline.store import info as info_mod
    return info_mod.store_info(db)
