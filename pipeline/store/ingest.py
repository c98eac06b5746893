"""Ingest stage: plot archives and radar sites into the store.

Entry point: :func:`ingest`.  One call is one transaction: the sites, the
re-placement of plots of moved sites and every file go in together or not at
all.  All files' headers are checked before the transaction begins; a file
whose data turns out unreadable half-way (a damaged Parquet page, a broken CSV
line) raises :class:`InputError` naming the file and rolls the whole call back.
Each file is recorded in ``ingested_files`` with its SHA-256; loading the same
content again adds nothing.  Every refused row lands in ``rejected_plots`` with
a reason (rules: ``sql/store/ingest/checked.sql``, bounds:
:class:`~pipeline.store.ingest_checks.IngestBounds`).  A file with no rows
loads nothing and is reported ``empty``.

Modules: ingest_files (which files, can they be read), ingest_checks (row
rules and bounds), ingest_geometry (both position forms, moved sites).
"""
from __future__ import annotations

import contextlib
import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.errors import InputError, RadalignError
from pipeline.store import sites as sites_mod
from pipeline.store import sqlfiles
from pipeline.store.db import connect, interruptible, transaction, utcnow
from pipeline.store.ingest_checks import TIME_EXPRESSIONS, IngestBounds, id_expressions, set_rules
from pipeline.store.ingest_files import (check_columns, complete_relation, expand_paths, file_format,
                                         is_empty_file, open_tabular, sha256_of, unreadable_error)
from pipeline.store.ingest_geometry import register_udfs, replace_at_moved_sites

__all__ = ["FileResult", "IngestSummary", "IngestBounds", "ingest", "expand_paths", "file_format",
           "check_columns"]


@dataclass
class FileResult:
    """What happened to one input file."""

    path: str
    status: str                  # "loaded", "already ingested" or "empty" (no rows: nothing loaded)
    format: str
    file_id: int | None = None
    rows_read: int = 0
    rows_stored: int = 0
    rows_rejected: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)   # e.g. skipped ASTERIX blocks
    adsb_stored: int = 0                                  # CAT021 reports of a recording stored in adsb_reports
    adsb_reasons: dict[str, int] = field(default_factory=dict)  # ... and refused, by reason

    @property
    def warning(self) -> str | None:
        """A line to show the user about this file, if any."""
        if self.status == "empty":
            return f"{self.path}: the file has no rows; nothing loaded"
        return None


@dataclass
class IngestSummary:
    files: list[FileResult]
    sites_loaded: int

    @property
    def rows_stored(self) -> int:
        return sum(f.rows_stored for f in self.files)

    @property
    def rows_rejected(self) -> int:
        return sum(f.rows_rejected for f in self.files)

    def reasons(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.files:
            for k, v in f.reasons.items():
                out[k] = out.get(k, 0) + v
        return out


def _may_repeat_keys(con: duckdb.DuckDBPyConnection) -> bool:
    """Whether two good rows of the file could share a plot key (radar, aircraft, time).

    Sorting the keys' 64-bit hashes in numpy is an order of magnitude faster than
    DuckDB's exact GROUP BY over millions of distinct keys; equal keys have equal
    hashes, so False is certain, and True (a repeat, a hash collision, or a refused
    row sharing a key) sends the file to the exact search (dup_keys_in_file.sql).
    """
    h = con.execute(sqlfiles.load("store/ingest/key_hashes")).fetchnumpy()["h"]
    if len(h) < 2:
        return False
    h = np.sort(np.asarray(h))
    return bool(np.any(h[1:] == h[:-1]))


def _load_one(con: duckdb.DuckDBPyConnection, path: Path, fmt: str, source, time_kind: str,
              digest: str, notes: dict[str, int]) -> FileResult:
    """Load one prepared source in the caller's (the call's) transaction.

    A failure while the file's data is read becomes an InputError naming the
    file when the file alone fails to scan (ingest_files.unreadable_error).
    """
    con.register("src_raw", source)
    try:
        return _insert_checked(con, path, fmt, time_kind, digest, notes)
    except duckdb.Error as exc:
        err = unreadable_error(path, fmt, exc)
        if err is None:
            raise
        raise err from exc
    finally:
        # After a failed statement the transaction is aborted and these fail too;
        # the caller rolls back (which drops the temp objects), and the original
        # error must not be masked by theirs.
        for stmt in ("DROP VIEW IF EXISTS src_final", "DROP VIEW IF EXISTS src_checked",
                     "DROP VIEW IF EXISTS src_canon", "DROP TABLE IF EXISTS dup_keys"):
            with contextlib.suppress(duckdb.Error):
                con.execute(stmt)
        with contextlib.suppress(Exception):
            con.unregister("src_raw")


def _insert_checked(con, path: Path, fmt: str, time_kind: str, digest: str, notes: dict[str, int]) -> FileResult:
    """Judge every row of src_raw, then insert the good ones into plots and the others into rejected_plots."""
    canonical = sqlfiles.load("store/ingest/canonical").replace("{time_expr}", TIME_EXPRESSIONS[time_kind])
    for name, expr in id_expressions(con, fmt).items():
        canonical = canonical.replace("{" + name + "}", expr)
    con.execute(canonical)
    con.execute(sqlfiles.load("store/ingest/checked"))
    rows_read, rows_good, tmin, tmax, complete = con.execute(sqlfiles.load("store/ingest/summary")).fetchall()[0]
    if rows_read == 0:
        return FileResult(str(path), "empty", fmt, notes=notes)
    far = dt.datetime(1, 1, 1)
    con.execute(sqlfiles.load("store/ingest/dup_keys"), {"tmin": tmin or far, "tmax": tmax or far})
    if _may_repeat_keys(con):
        con.execute(sqlfiles.load("store/ingest/dup_keys_in_file"))
    has_dups = con.execute("SELECT count(*) FROM dup_keys").fetchall()[0][0] > 0
    # Without duplicates src_final needs no join, keeps the file's row order, and
    # the plots go in without a sort.
    con.execute(sqlfiles.load("store/ingest/final" if has_dups else "store/ingest/final_clean"))
    order_by = "ORDER BY row_number" if has_dups else ""
    file_id = con.execute("SELECT nextval('file_id_seq')").fetchall()[0][0]
    any_rejected = has_dups or rows_good < rows_read
    if any_rejected:
        con.execute(sqlfiles.load("store/ingest/insert_rejected"), {"file_id": file_id})
    insert = "store/ingest/insert_complete" if complete else "store/ingest/insert_geometry"
    stored = con.execute(sqlfiles.load(insert).replace("{order_by}", order_by), {"file_id": file_id}).fetchall()[0][0]
    reasons = dict(con.execute(
        "SELECT reason, count(*) FROM rejected_plots WHERE file_id = ? GROUP BY reason ORDER BY 2 DESC, 1",
        [file_id]).fetchall()) if any_rejected else {}
    rejected = sum(reasons.values())
    if stored + rejected != rows_read:
        # Every row is either stored or refused with a reason: anything else is a bug here.
        raise RadalignError(f"{path}: internal error: {rows_read} rows read but {stored} stored and "
                            f"{rejected} rejected; nothing was written")
    con.execute("INSERT INTO ingested_files VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [file_id, str(path), path.stat().st_size, digest, fmt, rows_read, stored,
                 rejected, utcnow()])
    return FileResult(str(path), "loaded", fmt, file_id, rows_read, stored, rejected, reasons, notes)


def _prepare(con, path: Path, fmt: str, date: dt.date | None, decoded=None):
    """Open a file as a relation or Arrow table and check it; nothing is written.

    ``decoded``: the ASTERIX file's AsterixResult when already decoded.
    """
    notes: dict[str, int] = {}
    if fmt == "asterix":
        from pipeline import asterix
        result = decoded
        if result is None:
            site_table = con.sql("SELECT radar_id, sac, sic FROM sites").to_arrow_table()
            try:
                result = asterix.read_asterix(path, site_table, date)
            except asterix.AsterixError as exc:
                raise InputError(str(exc)) from exc   # the message names the file already
        table = result.table
        table = table.append_column("row_number", pa.array(np.arange(1, table.num_rows + 1)))
        notes = dict(result.skipped)
        rel = con.from_arrow(table)
        has_rn = False
    else:
        rel = open_tabular(con, path, fmt)
        has_rn = fmt == "parquet"
        if fmt == "csv":
            rel = rel.select(duckdb.StarExpression(),
                             duckdb.SQLExpression("row_number() OVER ()").alias("row_number"))
    kind = check_columns(path, rel.columns, rel.types, asterix=(fmt == "asterix"))
    return complete_relation(rel, has_rn), kind, notes


def _check_asterix(path: Path, date: dt.date | None) -> None:
    from pipeline import asterix
    try:
        asterix.check_asterix(path, date)
    except asterix.AsterixError as exc:
        raise InputError(str(exc)) from exc   # the message names the file already


def _decode_asterix(con, paths: list[Path], date: dt.date | None) -> dict:
    """Decode several ASTERIX recordings in parallel processes; {path: AsterixResult}."""
    if not paths:
        return {}
    from pipeline import asterix
    site_table = con.sql("SELECT radar_id, sac, sic FROM sites").to_arrow_table()
    try:
        return dict(zip(paths, asterix.read_many(paths, site_table, date)))
    except asterix.AsterixError as exc:
        raise InputError(str(exc)) from exc


def ingest(db_path: str | Path, patterns: list[str], sites_path: str | Path | None = None, *,
           date: dt.date | None = None, update_sites: bool = False,
           on_file: Callable[[FileResult], None] | None = None,
           bounds: IngestBounds | None = None) -> IngestSummary:
    """Load plot archives (and the radar sites) into the store at ``db_path``: all or nothing.

    Every file's header is checked before anything is written; then the sites,
    the plots of moved sites (``update_sites``) and every file are written in
    one transaction, so any failure (a damaged page, Ctrl-C) leaves the store as
    it was.  ``on_file`` is called with each file's result once committed.
    ``bounds``: the values a sensor can produce (default :class:`IngestBounds`).
    """
    bounds = (bounds or IngestBounds()).validate()
    paths = expand_paths(patterns)
    formats = [file_format(p) for p in paths]
    site_rows = sites_mod.read_sites(Path(sites_path)) if sites_path else None
    con = connect(db_path)
    try:
        register_udfs(con)
        with interruptible(con):
            check_files(con, paths, formats, date)
            digests = {p: sha256_of(p) for p in paths if not is_empty_file(p)}
            with transaction(con):
                n_sites = _store_sites(con, site_rows, sites_path, update_sites)
                set_rules(con, bounds, utcnow())
                results = _load_files(con, paths, formats, digests, date)
        for res in results:
            if on_file:
                on_file(res)
        return IngestSummary(results, n_sites)
    finally:
        con.close()


def check_files(con, paths: list[Path], formats: list[str], date: dt.date | None) -> None:
    """Check every file's header (columns, types, framing); nothing is written.

    A file of zero bytes passes: it loads nothing and is reported empty.
    """
    for path, fmt in zip(paths, formats):
        if is_empty_file(path):
            continue
        if fmt != "asterix":
            _prepare(con, path, fmt, date)
        else:
            _check_asterix(path, date)


def _store_sites(con, site_rows, sites_path, update_sites: bool) -> int:
    """Store the call's sites and place the stored plots of moved radars again; in the call's transaction."""
    n_sites = 0
    if site_rows is not None:
        n_sites, moved = sites_mod.store_sites(con, site_rows, Path(sites_path), update=update_sites)
        replace_at_moved_sites(con, moved, sites_path)
    if con.execute("SELECT count(*) FROM sites").fetchall()[0][0] == 0:
        raise InputError("no radar sites are stored yet: give --sites SITES")
    return n_sites


def _load_files(con, paths: list[Path], formats: list[str], digests: dict[Path, str],
                date: dt.date | None) -> list[FileResult]:
    """Load every file in the call's transaction; a content already stored (or loaded now) adds nothing."""
    known: dict[str, int] = {}          # content hash -> file_id, stored or loaded now
    for digest in set(digests.values()):
        rows = con.execute("SELECT file_id FROM ingested_files WHERE content_sha256 = ?", [digest]).fetchall()
        if rows:
            known[digest] = rows[0][0]
    first_of: dict[str, Path] = {}
    for path, fmt in zip(paths, formats):
        if fmt == "asterix" and path in digests and digests[path] not in known:
            first_of.setdefault(digests[path], path)
    decoded = _decode_asterix(con, list(first_of.values()), date)
    results = []
    for path, fmt in zip(paths, formats):
        digest = digests.get(path)
        if digest is None:
            res = FileResult(str(path), "empty", fmt)
        elif digest in known:
            res = FileResult(str(path), "already ingested", fmt, known[digest])
        else:
            result = decoded.pop(path, None)
            source, kind, notes = _prepare(con, path, fmt, date, result)
            res = _load_one(con, path, fmt, source, kind, digest, notes)
            if result is not None and result.adsb is not None and result.adsb.num_rows:
                # CAT021 records of the recording: ADS-B reports, same file id and transaction
                from pipeline.store import adsb
                adsb.load_recording(con, res, result.adsb, path, digest)
            if res.file_id is not None:
                known[digest] = res.file_id
        results.append(res)
    return results
