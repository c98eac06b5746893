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
  each file loads in one transaction, is recorded in ``ingested_files``
  (format ``adsb-parquet`` / ``adsb-csv``) and is skipped when its content
  was loaded before.
* CAT021 records of an ASTERIX recording given to ``ingest`` (decoded by
  :mod:`pipeline.asterix.cat021`): :func:`load_adsb` is called by the plot
  ingest in the recording's own transaction, under its file id.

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
from pipeline.store.ingest import (_TIME_EXPRESSIONS, FileResult, IngestSummary, _open_tabular, _time_kind,
                                   expand_paths, file_format, sha256_of)

__all__ = ["ADSB_COLUMNS", "REQUIRED_COLUMNS", "check_adsb_columns", "ingest_adsb", "load_adsb"]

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
    returns the kind of the time column (a key of ingest's _TIME_EXPRESSIONS)."""
    cols = dict(zip(columns, (str(t) for t in types)))
    for name in REQUIRED_COLUMNS:
        if name not in cols:
            raise InputError(f"{path}: missing required ADS-B column '{name}' (needed: "
                             f"{', '.join(REQUIRED_COLUMNS)})")
    try:
        return _time_kind(cols["time"])
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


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
    rel = _open_tabular(con, path, fmt)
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
    time_expr = _TIME_EXPRESSIONS[time_kind]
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


def _load_file(con, path: Path, fmt: str, digest: str) -> FileResult:
    source, kind = _open_file(con, path, fmt)
    file_id = con.execute("SELECT nextval('file_id_seq')").fetchall()[0][0]
    try:
        rows_read, stored, reasons = load_adsb(con, source, kind, file_id)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    con.execute("INSERT INTO ingested_files VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [file_id, str(path), path.stat().st_size, digest, f"adsb-{fmt}", rows_read, stored,
                 rows_read - stored, utcnow()])
    return FileResult(str(path), "loaded", f"adsb-{fmt}", file_id, rows_read, stored, rows_read - stored, reasons)


def ingest_adsb(db_path, patterns: list[str], *,
                on_file: Callable[[FileResult], None] | None = None) -> IngestSummary:
    """Load ADS-B report files (Parquet, CSV) into ``adsb_reports`` at ``db_path``.

    All files are checked before any is loaded; each loads in one transaction;
    a file whose content was loaded before adds nothing.  No sites are needed.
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
                _open_file(con, path, fmt)
            results = []
            known: dict[str, int] = {}
            for path, fmt in zip(paths, formats):
                digest = sha256_of(path)
                if digest not in known:
                    rows = con.execute("SELECT file_id FROM ingested_files WHERE content_sha256 = ?",
                                       [digest]).fetchall()
                    if rows:
                        known[digest] = rows[0][0]
                if digest in known:
                    res = FileResult(str(path), "already ingested", f"adsb-{fmt}", known[digest])
                else:
                    with transaction(con):
                        res = _load_file(con, path, fmt, digest)
                    known[digest] = res.file_id
                results.append(res)
                if on_file:
                    on_file(res)
            return IngestSummary(results, 0)
    finally:
        con.close()
