"""Ingest, the file side: which files, of what kind, and can they be read at all.

Everything here reads and writes nothing in the store, so any loader (plot
archives, ASTERIX recordings, ADS-B reports) can check all the files of a call
with it before the call's one transaction begins, and can turn a file that
fails half-way through its data into an :class:`InputError` naming the file and
what could not be read (:func:`unreadable_error`).
"""
from __future__ import annotations

import glob
import hashlib
import os
from pathlib import Path

import duckdb

from pipeline.errors import InputError

TABULAR_SUFFIXES = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv", ".csv.gz": "csv"}

# Every contract column, with the type an absent one gets.
CONTRACT_COLUMNS = {
    "radar_id": "VARCHAR", "aircraft_id": "VARCHAR", "time": "TIMESTAMP",
    "range_m": "DOUBLE", "azimuth_deg": "DOUBLE", "altitude_m": "DOUBLE",
    "pressure_altitude_ft": "DOUBLE", "lat_deg": "DOUBLE", "lon_deg": "DOUBLE",
    "associable": "BOOLEAN", "mode_3a": "VARCHAR", "track_number": "INTEGER",
    "report_type": "VARCHAR",
}
HEIGHT_COLUMNS = ("altitude_m", "pressure_altitude_ft")
# Column types no conversion can read a value from: the file is refused, naming the column.
_UNREADABLE_TYPES = ("[]", "STRUCT", "MAP", "UNION", "BLOB", "BIT", "INTERVAL")


def expand_paths(patterns: list[str]) -> list[Path]:
    """Expand glob patterns; a literal path that does not exist is an error."""
    out: list[Path] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            matches = sorted(glob.glob(pattern, recursive=True))
            if not matches:
                raise InputError(f"{pattern}: no file matches this pattern")
            out.extend(Path(m) for m in matches if os.path.isfile(m))
        else:
            path = Path(pattern)
            if not path.is_file():
                raise InputError(f"{pattern}: no such file")
            out.append(path)
    seen, unique = set(), []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def file_format(path: Path) -> str:
    """'parquet', 'csv' or 'asterix' from the file name; InputError otherwise."""
    name = path.name.lower()
    for suffix, fmt in TABULAR_SUFFIXES.items():
        if name.endswith(suffix):
            return fmt
    from pipeline import asterix
    if asterix.is_asterix_path(path):
        return "asterix"
    raise InputError(f"{path}: unknown file type (expected .parquet, .csv or an ASTERIX "
                     f"recording: {', '.join(sorted(asterix.ASTERIX_SUFFIXES))})")


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def is_empty_file(path: Path) -> bool:
    """A file of zero bytes: nothing to load (not an unreadable file)."""
    return path.stat().st_size == 0


def open_tabular(con: duckdb.DuckDBPyConnection, path: Path, fmt: str) -> duckdb.DuckDBPyRelation:
    """A relation over the file; the path is passed as a value, never as SQL text."""
    try:
        if fmt == "parquet":
            return con.read_parquet(str(path), file_row_number=True)
        # Every column is read as text and converted row by row in canonical.sql:
        # identifiers stay text ("012345" is an aircraft, not the number 12345), and
        # a bad value far down the file (beyond what the type sniffer samples) is a
        # refused row, not a conversion error that aborts the whole file.
        return con.read_csv(str(path), header=True, all_varchar=True)
    except duckdb.Error as exc:
        raise InputError(f"{path}: cannot read as {fmt}: {_first_line(exc)}") from exc


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    # DuckDB's CSV errors say what was wrong on a later line (the line itself is not repeated).
    detail = [ln for ln in lines[1:4] if ln.startswith("Expected")]
    return "; ".join([lines[0].rstrip(": ")] + detail)


def _time_kind(dtype: str) -> str:
    t = dtype.upper()
    if t.startswith("TIMESTAMP WITH TIME ZONE") or t == "TIMESTAMPTZ":
        return "timestamptz"
    if t.startswith("TIMESTAMP") or t == "DATE":
        return "timestamp"
    if t in {"DOUBLE", "FLOAT", "REAL", "BIGINT", "INTEGER", "SMALLINT", "TINYINT",
             "HUGEINT", "UBIGINT", "UINTEGER", "USMALLINT", "UTINYINT"} or t.startswith("DECIMAL"):
        return "number"
    if t == "VARCHAR":
        return "text"
    raise InputError(f"column 'time' has type {dtype}: expected TIMESTAMP or seconds since 1970")


def time_kind(path: Path, dtype: str) -> str:
    """The kind of a file's time column (a key of ingest_checks.TIME_EXPRESSIONS) from its type;
    InputError naming the file if no kind reads it."""
    try:
        return _time_kind(dtype)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def check_columns(path: Path, columns: list[str], types: list[str], *, asterix: bool = False) -> str:
    """Raise InputError naming the file and column if the file cannot be ingested.

    Returns the kind of its time column.
    """
    cols = dict(zip(columns, (str(t) for t in types)))
    required = ["radar_id", "time"] + ([] if asterix else ["aircraft_id"])
    for name in required:
        if name not in cols:
            raise InputError(f"{path}: missing required column '{name}'")
    if not any(h in cols for h in HEIGHT_COLUMNS):
        raise InputError(f"{path}: missing height columns: need 'altitude_m' (geometric height above "
                         f"the WGS84 ellipsoid, m) or 'pressure_altitude_ft' (Mode C/S pressure "
                         f"altitude, ft), or both")
    has_polar = "range_m" in cols or "azimuth_deg" in cols
    has_geo = "lat_deg" in cols or "lon_deg" in cols
    if not has_polar and not has_geo:
        raise InputError(f"{path}: missing position columns: need 'range_m' and 'azimuth_deg' "
                         f"(polar form) or 'lat_deg' and 'lon_deg' (geographic form)")
    for a, b in (("range_m", "azimuth_deg"), ("azimuth_deg", "range_m"),
                 ("lat_deg", "lon_deg"), ("lon_deg", "lat_deg")):
        if a in cols and b not in cols:
            raise InputError(f"{path}: column '{a}' is present but '{b}' is missing")
    for name, dtype in cols.items():
        if name in CONTRACT_COLUMNS and name != "time" and any(k in dtype.upper() for k in _UNREADABLE_TYPES):
            raise InputError(f"{path}: column '{name}' has type {dtype}: expected "
                             f"{'text' if CONTRACT_COLUMNS[name] == 'VARCHAR' else 'a number'}")
    return time_kind(path, cols["time"])


def complete_relation(rel: duckdb.DuckDBPyRelation, has_row_number: bool) -> duckdb.DuckDBPyRelation:
    """Project the contract's columns, adding absent ones as typed NULLs."""
    present = set(rel.columns)
    exprs = []
    if has_row_number:
        # 1-based, as an engineer counts rows of a file.
        exprs.append((duckdb.ColumnExpression("file_row_number") + duckdb.ConstantExpression(1)).alias("row_number"))
    elif "row_number" in present:
        exprs.append(duckdb.ColumnExpression("row_number"))
    for name, sqltype in CONTRACT_COLUMNS.items():
        if name in present:
            exprs.append(duckdb.ColumnExpression(name))
        else:
            exprs.append(duckdb.ConstantExpression(None).cast(sqltype).alias(name))
    return rel.select(*exprs)


def unreadable_error(path: Path, fmt: str, exc: BaseException) -> InputError | None:
    """The InputError for a file whose data (not header) cannot be read, or None.

    Called when loading a file failed: the file is scanned again on its own in a
    fresh in-memory database.  If that scan fails too, the file is at fault and
    the error names it (and, for Parquet, the first column that cannot be
    decoded); if it succeeds, the failure was not the file's and None is
    returned (the caller re-raises the original error).
    """
    if fmt not in ("parquet", "csv"):
        return None
    scratch = duckdb.connect()
    try:
        try:
            rel = open_tabular(scratch, path, fmt)
            # Casting every value to text makes every page of every column be decoded.
            rel.aggregate(", ".join(f'count(CAST("{_quote(c)}" AS VARCHAR))' for c in rel.columns)).fetchall()
        except InputError as err:
            return err
        except duckdb.Error as err:
            where = _damaged_column(scratch, path) if fmt == "parquet" else None
            what = f"column '{where}' cannot be decoded" if where else "its data cannot be read"
            return InputError(f"{path}: cannot read as {fmt}: {what} ({_first_line(err)}); "
                              f"nothing was written")
        return None
    finally:
        scratch.close()


def _quote(name: str) -> str:
    return name.replace('"', '""')


def _damaged_column(con: duckdb.DuckDBPyConnection, path: Path) -> str | None:
    """The first Parquet column whose values cannot be decoded, if one alone fails."""
    rel = con.read_parquet(str(path))
    for name in rel.columns:
        try:
            rel.aggregate(f'count(CAST("{_quote(name)}" AS VARCHAR))').fetchall()
        except duckdb.Error:
            return name
    return None
