"""Read-only ad-hoc SQL over the store, and table formatting for the CLI."""
from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
from pathlib import Path

import duckdb

from pipeline.errors import InputError
from pipeline.store.db import connect


# Statement types `radalign sql` runs; anything else (INSERT, CREATE, COPY,
# ATTACH, INSTALL, ...) is refused before it reaches the (read-only) database.
READ_STATEMENTS = ("SELECT", "EXPLAIN", "PRAGMA", "SET", "VARIABLE_SET", "CALL", "MULTI")


def check_read_only(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """InputError unless every statement of ``sql`` only reads."""
    try:
        statements = con.extract_statements(sql)
    except duckdb.Error as exc:
        raise InputError(f"SQL error: {str(exc).splitlines()[0]}") from None
    if not statements:
        raise InputError("no SQL statement given")
    for i, st in enumerate(statements, 1):
        kind = str(st.type).rsplit(".", 1)[-1]
        if kind not in READ_STATEMENTS:
            where = f" (statement {i})" if len(statements) > 1 else ""
            raise InputError(f"`radalign sql` is read-only: a {kind} statement{where} is not allowed; "
                             f"only queries (SELECT, WITH, DESCRIBE, SHOW, EXPLAIN, PRAGMA) run here")


def run_query(db_path: str | Path, sql: str, *, wait_s: float = 10.0) -> tuple[list[str], list[tuple]]:
    """Run a query on a read-only connection; (column names, rows) of its last statement.

    A statement that would write fails with :class:`InputError`: it is refused
    by its type, and the file is opened read-only anyway, so nothing can
    change.  Any SQL error is an InputError too.  While another process holds
    the file for writing the open is retried for ``wait_s`` seconds, then
    :class:`~pipeline.errors.StoreBusyError` says so.
    """
    con = connect(db_path, read_only=True, wait_s=wait_s)
    try:
        check_read_only(con, sql)
        try:
            rel = con.sql(sql)
            if rel is None:
                return [], []
            return list(rel.columns), rel.fetchall()
        except duckdb.Error as exc:
            msg = str(exc).splitlines()[0]
            if "read-only" in msg.lower() or "read only" in msg.lower():
                raise InputError(f"the database is opened read-only for `radalign sql`: {msg}") from None
            raise InputError(f"SQL error: {msg}") from None
    finally:
        con.close()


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


FORMATS = ("table", "csv", "json")


def check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise InputError(f"unknown --format {fmt!r}: expected table, csv or json")
    return fmt


def format_rows(columns: list[str], rows: list[tuple], fmt: str = "table") -> str:
    """Render rows as an aligned text table, CSV or JSON (a list of objects)."""
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow(["" if v is None else (v.isoformat() if isinstance(v, dt.datetime) else v) for v in row])
        return buf.getvalue()
    if fmt == "json":
        def conv(v):
            if isinstance(v, (dt.datetime, dt.date)):
                return v.isoformat()
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v
        return json.dumps([{c: conv(v) for c, v in zip(columns, row)} for row in rows], indent=1, default=str) + "\n"
    check_format(fmt)
    cells = [[_cell(v) for v in row] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)),
             "  ".join("-" * w for w in widths)]
    for r in cells:
        lines.append("  ".join(v.rjust(w) if _numeric(v) else v.ljust(w) for v, w in zip(r, widths)))
    lines.append(f"({len(rows)} row{'s' if len(rows) != 1 else ''})")
    return "\n".join(lines) + "\n"


def _numeric(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False
