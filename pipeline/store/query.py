"""Read-only ad-hoc SQL over the store, streamed as Arrow record batches, and its output formats.

Entry points: :func:`open_for_queries` (the locked-down connection),
:func:`query_reader` (one checked statement as a ``pyarrow.RecordBatchReader``),
:func:`write_query` (what ``radalign sql`` prints), :func:`format_rows` (a small
in-memory result as an aligned text table).  What a statement may do is decided
in :mod:`pipeline.store.sqlguard`.

Memory: CSV and JSON are written batch by batch as DuckDB produces them, so
``SELECT * FROM plots`` of any size runs in bounded memory; the table format
keeps at most ``limit`` rows and counts the rest.
"""
from __future__ import annotations

import contextlib
import csv
import datetime as dt
import decimal
import io
import json
import math
from pathlib import Path
from typing import BinaryIO, Iterator

import duckdb
import pyarrow as pa

from pipeline.errors import InputError
from pipeline.store.db import connect, interruptible
from pipeline.store.sqlguard import check_statement

FORMATS = ("table", "csv", "json")
DEFAULT_LIMIT = 1000          # rows the table format prints
BATCH_ROWS = 65_536           # rows per Arrow batch: a few MB per batch whatever the table

# Set when the connection opens, before the configuration is locked: no
# extension is fetched or loaded behind the user's back (``read_csv('https://…')``
# would install httpfs), and the query cannot see this process's Python objects.
QUERY_CONFIG = {
    "autoinstall_known_extensions": False,
    "autoload_known_extensions": False,
    "allow_community_extensions": False,
    "python_enable_replacements": False,
}


def check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise InputError(f"unknown --format {fmt!r}: expected table, csv or json")
    return fmt


def open_for_queries(db_path: str | Path, *, wait_s: float = 10.0) -> duckdb.DuckDBPyConnection:
    """A read-only connection with extension auto-install/auto-load off and its configuration locked.

    After ``lock_configuration`` no ``SET``/``PRAGMA``/``enable_logging`` can
    change a setting (log or profile paths, threads, memory), whatever path a
    statement takes.  While a writer holds the file the open is retried for
    ``wait_s`` seconds, then :class:`~pipeline.errors.StoreBusyError`.
    """
    con = connect(db_path, read_only=True, wait_s=wait_s, config=QUERY_CONFIG)
    try:
        con.execute("SET enable_progress_bar = false")     # no bar on stderr of scripts
        con.execute("SET lock_configuration = true")
    except BaseException:
        con.close()
        raise
    return con


def _sql_error(exc: Exception) -> InputError:
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if "read-only" in msg.lower() or "read only" in msg.lower():
        return InputError(f"the database is opened read-only for `radalign sql`: {msg}")
    return InputError(f"SQL error: {msg}")


@contextlib.contextmanager
def query_reader(db_path: str | Path, sql: str, *, wait_s: float = 10.0,
                 batch_rows: int = BATCH_ROWS) -> Iterator[pa.RecordBatchReader]:
    """The result of one checked, reading statement as a stream of Arrow record batches.

    The statement is refused (:class:`InputError`, exit 2) unless
    :func:`pipeline.store.sqlguard.check_statement` lets it through; an SQL
    error, raised while opening or while reading, is an InputError too.
    Ctrl-C interrupts the query.
    """
    con = open_for_queries(db_path, wait_s=wait_s)
    try:
        with interruptible(con):
            text = check_statement(con, sql)
            try:
                reader = con.sql(text).to_arrow_reader(batch_rows)
            except duckdb.Error as exc:
                raise _sql_error(exc) from None
            yield _Checked(reader)
    finally:
        con.close()


class _Checked:
    """A RecordBatchReader whose DuckDB errors (raised while it is read) become InputErrors."""

    def __init__(self, reader):
        self._reader = reader
        self.schema = reader.schema

    def __iter__(self):
        it = iter(self._reader)
        while True:
            try:
                batch = next(it)
            except StopIteration:
                return
            except (duckdb.Error, pa.ArrowException) as exc:
                raise _sql_error(exc) from None
            yield batch

    def read_all(self) -> pa.Table:
        return pa.Table.from_batches(list(self), schema=self.schema)


def read_query(db_path: str | Path, sql: str, *, wait_s: float = 10.0) -> pa.Table:
    """The whole result of one reading statement as a pyarrow Table (for the API and tests)."""
    with query_reader(db_path, sql, wait_s=wait_s) as reader:
        return reader.read_all()


# ------------------------------------------------------------------ output

def write_query(db_path: str | Path, sql: str, out: BinaryIO, *, fmt: str = "table",
                limit: int = DEFAULT_LIMIT, wait_s: float = 10.0) -> int:
    """Run one reading statement and write its result to ``out`` (bytes); the number of rows."""
    check_format(fmt)
    with query_reader(db_path, sql, wait_s=wait_s) as reader:
        return write_batches(reader, out, fmt=fmt, limit=limit)


def write_batches(reader, out: BinaryIO, *, fmt: str = "table", limit: int = DEFAULT_LIMIT) -> int:
    """Write a stream of record batches as a table, CSV or JSON; the number of rows in the stream."""
    check_format(fmt)
    if fmt == "csv":
        return _write_csv(reader, out)
    if fmt == "json":
        return _write_json(reader, out)
    return _write_table(reader, out, limit)


def _needs_text(typ: pa.DataType) -> bool:
    """Types pyarrow's CSV writer cannot write: written as their text instead."""
    return (pa.types.is_nested(typ) or pa.types.is_interval(typ) or pa.types.is_dictionary(typ)
            or pa.types.is_binary(typ) or pa.types.is_large_binary(typ) or pa.types.is_time(typ)
            or isinstance(typ, pa.ExtensionType))


def _as_text_column(column: pa.Array) -> pa.Array:
    return pa.array([None if v is None else _json_text(v) for v in column.to_pylist()], pa.string())


def _json_text(value) -> str:
    if isinstance(value, (str, int, float)):
        return str(value)
    return json.dumps(_jsonable(value), default=str)


def _write_csv(reader, out: BinaryIO) -> int:
    names = reader.schema.names
    header = io.StringIO()
    csv.writer(header, lineterminator="\n").writerow(names)
    out.write(header.getvalue().encode())
    as_text = [i for i, f in enumerate(reader.schema) if _needs_text(f.type)]
    import pyarrow.csv as pacsv      # here: a run's summary (format_rows) needs neither this nor pyarrow.compute
    plain = pacsv.WriteOptions(include_header=False, quoting_style="none")
    quoted = pacsv.WriteOptions(include_header=False, quoting_style="needed")
    n = 0
    for batch in reader:
        if as_text:
            cols = list(batch.columns)
            for i in as_text:
                cols[i] = _as_text_column(cols[i])
            batch = pa.RecordBatch.from_arrays(cols, names=names)
        buf = io.BytesIO()
        try:
            # Unquoted where no value needs quotes (`cut -d,` works); a batch with
            # a comma, quote or newline in a text is written quoted (still CSV).
            pacsv.write_csv(batch, buf, plain)
        except pa.ArrowInvalid:
            buf = io.BytesIO()
            pacsv.write_csv(batch, buf, quoted)
        out.write(buf.getvalue())
        n += batch.num_rows
    return n


def _jsonable(value):
    if isinstance(value, (dt.datetime, dt.date, dt.time)):
        return value.isoformat()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, decimal.Decimal):
        return float(value)
    if isinstance(value, dt.timedelta):
        return value.total_seconds()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def _json_ready(column: pa.Array) -> tuple[pa.Array, bool]:
    """(column, whether its Python values still need _jsonable): the common types are made
    JSON-ready in Arrow, so that only nested and rare types go value by value through Python."""
    import pyarrow.compute as pc
    typ = column.type
    if pa.types.is_floating(typ):
        return pc.if_else(pc.is_finite(column), column, None), False      # NaN, inf -> null
    if pa.types.is_decimal(typ):
        return pc.cast(column, pa.float64()), False
    if pa.types.is_timestamp(typ) or pa.types.is_date(typ):
        # ISO 8601 text; no time zone: the store keeps naive UTC
        if pa.types.is_date(typ):
            return pc.strftime(column, format="%Y-%m-%d"), False
        text = pc.strftime(column, format="%Y-%m-%dT%H:%M:%S")        # %S carries the fraction
        return pc.replace_substring_regex(text, r"\.0+$", ""), False   # as datetime.isoformat()
    if pa.types.is_string(typ) or pa.types.is_large_string(typ) or pa.types.is_integer(typ) \
            or pa.types.is_boolean(typ) or pa.types.is_null(typ):
        return column, False
    return column, True


def _write_json(reader, out: BinaryIO) -> int:
    """A JSON array of objects, one object per line."""
    names = reader.schema.names
    out.write(b"[")
    n = 0
    for batch in reader:
        ready = [_json_ready(c) for c in batch.columns]
        columns = [c.to_pylist() for c, _ in ready]
        slow = [i for i, (_, needs) in enumerate(ready) if needs]
        for i in slow:
            columns[i] = [_jsonable(v) for v in columns[i]]
        dumps = json.dumps
        lines = [dumps(dict(zip(names, row)), default=str) for row in zip(*columns)]
        if lines:
            out.write((("\n" if n == 0 else ",\n") + ",\n".join(lines)).encode())
        n += batch.num_rows
    out.write(b"\n]\n")
    return n


def _write_table(reader, out: BinaryIO, limit: int) -> int:
    if limit < 0:
        raise InputError(f"--limit must be >= 0, got {limit}")
    rows: list[tuple] = []
    n = 0
    for batch in reader:
        if len(rows) < limit:
            take = batch.slice(0, limit - len(rows))
            rows.extend(zip(*(c.to_pylist() for c in take.columns)) if take.num_columns else
                        [()] * take.num_rows)
        n += batch.num_rows            # the rest is counted, not kept
    out.write(format_rows(reader.schema.names, rows, total=n).encode())
    return n


# ------------------------------------------------------------------ text table

def _cell(value) -> str:
    if value is None:
        return "NULL"
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if value == 0:
            return "0"                     # not "-0"
        return f"{value:.10g}"
    if isinstance(value, dt.datetime):
        return value.isoformat(sep=" ")
    return str(value)


def _numeric(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def format_rows(columns: list[str], rows: list[tuple], *, total: int | None = None) -> str:
    """Rows as an aligned text table; with ``total`` > len(rows), says how many were left out."""
    cells = [[_cell(v) for v in row] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)),
             "  ".join("-" * w for w in widths)]
    for r in cells:
        lines.append("  ".join(v.rjust(w) if _numeric(v) else v.ljust(w) for v, w in zip(r, widths)))
    total = len(rows) if total is None else total
    if total > len(rows):
        lines.append(f"({total} rows; the first {len(rows)} shown, {total - len(rows)} left out: "
                     f"use --limit N, or --format csv for all)")
    else:
        lines.append(f"({total} row{'s' if total != 1 else ''})")
    return "\n".join(lines) + "\n"
