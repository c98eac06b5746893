"""ADS-B reports into the store: ``adsb_reports`` (and ``rejected_adsb_reports``).

Two ways in, one validation (``sql/store/adsb/checked.sql``):

* ``radalign ingest FILE... --adsb`` (:func:`ingest_adsb`): Parquet or CSV
  files with the columns ``aircraft_id`` (ICAO 24-bit address, 6 hex digits,
  any case), ``time`` (UTC time of applicability: TIMESTAMP, or seconds
  since 1970 UTC, as for plots), ``lat_deg``, ``lon_deg`` (WGS84),
  ``geometric_altitude_m`` (above the WGS84 ellipsoid; may be NULL in rows
  that give ``pressure_altitude_ft``), optional ``pressure_altitude_ft``,
  ``nacp``, ``nic``, ``nucp``; extra columns are ignored.  As for plots:
  every file is checked before any is loaded (a missing column or an
  unreadable file is an InputError naming both, and nothing is written);
  one call is one transaction (a file whose data turns out unreadable
  half-way rolls the whole call back); each file is recorded in
  ``ingested_files`` (format ``adsb-parquet`` / ``adsb-csv``) and is skipped
  when its content was loaded before; a file of zero bytes is reported empty.
* CAT021 records of an ASTERIX recording given to ``ingest`` (decoded by
  :mod:`pipeline.asterix.cat021`): :func:`load_recording` is called by the
  plot ingest in the call's transaction, under the recording's file id.

Refused rows go to ``rejected_adsb_reports`` with a reason: NULL/NaN or
non-numeric values, an aircraft_id that is not six hex digits, a time that
is not one, |lat| > 90, longitude outside [-180, 360], no height at all,
NACp/NIC outside 0..11 or NUCp outside 0..9, and a duplicate (same
aircraft and time in the file, after its first row, or already stored).
"""
from __future__ import annotations

import contextlib
import datetime as dt
from pathlib import Path
from typing import Callable

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.errors import InputError
from pipeline.store import sqlfiles
from pipeline.store.db import connect, interruptible, transaction, utcnow
from pipeline.store.ingest import FileResult, IngestSummary
from pipeline.store.ingest_checks import TIME_EXPRESSIONS
from pipeline.store.ingest_files import (expand_paths, file_format, is_empty_file, open_tabular, sha256_of,
                                         time_kind, unreadable_error)

__all__ = ["ADSB_COLUMNS", "REQUIRED_COLUMNS", "check_adsb_columns", "ingest_adsb", "load_adsb",
           "load_recording"]

# every column adsb_raw carries, with the type an absent one gets
ADSB_COLUMNS = {
    "aircraft_id": "VARCHAR", "time": "TIMESTAMP", "lat_deg": "DOUBLE", "lon_deg": "DOUBLE",
    "geometric_altitude_m": "DOUBLE", "pressure_altitude_ft": "DOUBLE",
    "nacp": "DOUBLE", "nic": "DOUBLE", "nucp": "DOUBLE",
    "sac": "SMALLINT", "sic": "SMALLINT", "time_source": "VARCHAR",
}
REQUIRED_COLUMNS = ("aircraft_id", "time", "lat_deg", "lon_deg", "geometric_altitude_m")
# columns only the CAT021 reader fills in; a file's columns of these names are ignored
_RECORDING_ONLY = ("sac", "sic", "time_source")


def check_adsb_columns(path, columns: list[str], types: list) -> str:
    """InputError naming the file and column unless the ADS-B columns are there;
    returns the kind of the time column (a key of ingest_checks.TIME_EXPRESSIONS)."""
    cols = dict(zip(columns, (str(t) for t in types)))
    for name in REQUIRED_COLUMNS:
        if name not in cols:
            raise InputError(f"{path}: missing required ADS-B column '{name}' (needed: "
                             f"{', '.join(REQUIRED_COLUMNS)})")
    return time_kind(path, cols["time"])


def _complete(rel: duckdb.DuckDBPyRelation, row_number: duckdb.Expression, from_file: bool):
    """The relation with every ADS-B column (absent ones as typed NULLs) and row_number."""
    present = set(rel.columns)
    exprs = [row_number.alias("row_number")]
    for name, sqltype in ADSB_COLUMNS.items():
        if name in present and not (from_file and name in _RECORDING_ONLY):
            exprs.append(duckdb.ColumnExpression(name))
        else:
            exprs.append(duckdb.ConstantExpression(None).cast(sqltype).alias(name))
    return rel.select(*exprs)


def _open_file(con, path: Path, fmt: str):
    """(relation, time kind) of an ADS-B Parquet/CSV file; nothing is written."""
    rel = open_tabular(con, path, fmt)
    kind = check_adsb_columns(path, rel.columns, rel.types)
    if fmt == "parquet":   # 1-based, as an engineer counts rows of a file
        number = duckdb.ColumnExpression("file_row_number") + duckdb.ConstantExpression(1)
    else:
        number = duckdb.SQLExpression("row_number() OVER ()")
    return _complete(rel, number, from_file=True), kind


def load_adsb(con, source, time_kind: str, file_id: int) -> tuple[int, int, dict[str, int]]:
    """Validate and store one source's ADS-B rows under ``file_id``, in the caller's
    transaction; (rows read, rows stored, {reason: count} of the refused ones).

    ``source``: a relation or an Arrow table with the :data:`ADSB_COLUMNS` and
    ``row_number`` (an Arrow table may lack any but the required ones).
    """
    if isinstance(source, pa.Table):
        if "row_number" not in source.column_names:
            source = source.append_column("row_number", pa.array(np.arange(1, source.num_rows + 1)))
        source = _complete(con.from_arrow(source), duckdb.ColumnExpression("row_number"), from_file=False)
    time_expr = TIME_EXPRESSIONS[time_kind]
    con.register("adsb_raw", source)
    try:
        rows_read, tmin, tmax = con.execute(
            sqlfiles.load("store/adsb/summary").replace("{time_expr}", time_expr)).fetchall()[0]
        far = dt.datetime(1, 1, 1)
        con.execute(sqlfiles.load("store/adsb/checked").replace("{time_expr}", time_expr),
                    {"tmin": tmin or far, "tmax": tmax or far})
        con.execute(sqlfiles.load("store/adsb/insert"), {"file_id": file_id})
        con.execute(sqlfiles.load("store/adsb/insert_rejected"), {"file_id": file_id})
        reasons = dict(con.execute(sqlfiles.load("store/adsb/reasons")).fetchall())
    except (duckdb.ConversionException, duckdb.InvalidInputException, duckdb.IOException) as exc:
        raise InputError(f"cannot read the ADS-B rows: {str(exc).splitlines()[0]}") from exc
    finally:
        with contextlib.suppress(duckdb.Error):
            con.execute("DROP TABLE IF EXISTS adsb_checked")
        with contextlib.suppress(Exception):
            con.unregister("adsb_raw")
    return rows_read, rows_read - sum(reasons.values()), reasons


def _record_file(con, file_id: int, path: Path, fmt: str, digest: str,
                 rows_read: int, stored: int) -> None:
    con.execute("INSERT INTO ingested_files VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [file_id, str(path), path.stat().st_size, digest, fmt, rows_read, stored,
                 rows_read - stored, utcnow()])


def load_recording(con, res: FileResult, table: pa.Table, path: Path, digest: str) -> None:
    """Store the CAT021 reports (``table``) of the recording whose plots gave ``res``,
    under its file id, in the plot ingest's transaction; ``res`` gets the counts.

    A recording without CAT048 plots (``res`` empty) is recorded here, for its
    ADS-B reports, with no plots.
    """
    if res.file_id is None:
        res.file_id = con.execute("SELECT nextval('file_id_seq')").fetchall()[0][0]
        _record_file(con, res.file_id, path, res.format, digest, 0, 0)
        res.status = "loaded"
    try:
        _, res.adsb_stored, res.adsb_reasons = load_adsb(con, table, "timestamptz", res.file_id)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _load_file(con, path: Path, fmt: str, digest: str) -> FileResult:
    """Load one checked ADS-B file in the caller's (the call's) transaction."""
    source, kind = _open_file(con, path, fmt)
    file_id = con.execute("SELECT nextval('file_id_seq')").fetchall()[0][0]
    try:
        rows_read, stored, reasons = load_adsb(con, source, kind, file_id)
    except (InputError, duckdb.Error) as exc:
        # A file whose data (not header) cannot be read is named as such; else the error as it was.
        err = unreadable_error(path, fmt, exc)
        if err is not None:
            raise err from exc
        if isinstance(exc, InputError):
            raise InputError(f"{path}: {exc}") from None
        raise
    _record_file(con, file_id, path, f"adsb-{fmt}", digest, rows_read, stored)
    return FileResult(str(path), "loaded", f"adsb-{fmt}", file_id, rows_read, stored, rows_read - stored, reasons)


def ingest_adsb(db_path, patterns: list[str], *,
                on_file: Callable[[FileResult], None] | None = None) -> IngestSummary:
    """Load ADS-B report files (Parquet, CSV) into ``adsb_reports`` at ``db_path``: all or nothing.

    All files are checked before any is loaded; then every file is loaded in
    one transaction, so any failure leaves the store as it was; a file whose
    content was loaded before adds nothing, a file of zero bytes is reported
    empty.  No sites are needed.  ``on_file`` is called with each file's
    result once committed.
    """
    paths = expand_paths(patterns)
    formats = [file_format(p) for p in paths]
    for path, fmt in zip(paths, formats):
        if fmt not in ("parquet", "csv"):
            raise InputError(f"{path}: --adsb takes Parquet or CSV files (CAT021 recordings are read "
                             "without --adsb, beside the plots)")
    con = connect(db_path)
    try:
        with interruptible(con):
            for path, fmt in zip(paths, formats):
                if not is_empty_file(path):
                    _open_file(con, path, fmt)
            digests = {p: sha256_of(p) for p in paths if not is_empty_file(p)}
            with transaction(con):
                results = _load_files(con, paths, formats, digests)
        for res in results:
            if on_file:
                on_file(res)
        return IngestSummary(results, 0)
    finally:
        con.close()


def _load_files(con, paths: list[Path], formats: list[str], digests: dict[Path, str]) -> list[FileResult]:
    """Load every ADS-B file in the call's transaction; a content already stored (or loaded now) adds nothing."""
    known: dict[str, int] = {}
    results = []
    for path, fmt in zip(paths, formats):
        digest = digests.get(path)
        if digest is not None and digest not in known:
            rows = con.execute("SELECT file_id FROM ingested_files WHERE content_sha256 = ?",
                               [digest]).fetchall()
            if rows:
                known[digest] = rows[0][0]
        if digest is None:
            res = FileResult(str(path), "empty", f"adsb-{fmt}")
        elif digest in known:
            res = FileResult(str(path), "already ingested", f"adsb-{fmt}", known[digest])
        else:
            res = _load_file(con, path, fmt, digest)
            known[digest] = res.file_id
        results.append(res)
    return results
