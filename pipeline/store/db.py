"""The embedded DuckDB store: opening, schema migrations, locking, Ctrl-C.

DuckDB lets one process hold a file read-write, or any number of processes hold
it read-only.  Long computations therefore read through a read-only
connection and write their results in one short read-write transaction, so
that ad-hoc queries are answered while a nightly run is in progress.
"""
from __future__ import annotations

import contextlib
import datetime as dt
import signal
import threading
import time
from pathlib import Path

import duckdb

from pipeline.store import DEFAULT_DB, sqlfiles
from pipeline.errors import InputError, StoreBusyError

SCHEMA_VERSION = 4


def utcnow() -> dt.datetime:
    """Current UTC time as a naive datetime (the store keeps naive UTC TIMESTAMPs)."""
    return dt.datetime.now(dt.timezone.utc).replace(tzinfo=None)


def _is_lock_error(exc: Exception) -> bool:
    text = str(exc).lower()
    return "lock" in text and ("conflict" in text or "could not set lock" in text)


def connect(db_path: str | Path = DEFAULT_DB, *, read_only: bool = False,
            wait_s: float = 10.0, memory_limit: str | None = None,
            temp_directory: str | Path | None = None) -> duckdb.DuckDBPyConnection:
    """Open the store, retrying while another process holds a conflicting lock.

    A read-write open creates the file and applies pending migrations.  A
    read-only open of a file that does not exist is an :class:`InputError`.
    Sessions always run in UTC.
    """
    db_path = Path(db_path)
    if read_only and not db_path.exists():
        raise InputError(f"database {db_path} does not exist (run `radalign ingest` first)")
    config = {}
    if memory_limit:
        config["memory_limit"] = memory_limit
    if temp_directory:
        config["temp_directory"] = str(temp_directory)
    deadline = time.monotonic() + wait_s
    delay = 0.05
    while True:
        try:
            con = duckdb.connect(str(db_path), read_only=read_only, config=config)
            break
        except duckdb.Error as exc:
            if not _is_lock_error(exc):
                raise InputError(f"cannot open database {db_path}: {exc}") from exc
            if time.monotonic() >= deadline:
                mode = "read" if read_only else "write"
                raise StoreBusyError(
                    f"database {db_path} is locked by another process; could not open it "
                    f"for {mode} within {wait_s:.0f} s (a run or ingest is writing; try again)"
                ) from exc
            time.sleep(delay)
            delay = min(delay * 2, 0.5)
    try:
        con.execute("SET TimeZone = 'UTC'")
        if not read_only:
            if schema_version(con) > SCHEMA_VERSION:
                check_version(con, db_path)      # raises, naming the file
            migrate(con)
        else:
            check_version(con, db_path)
    except BaseException:
        # Do not leave the file open (and locked) behind a refused open.
        con.close()
        raise
    return con


def schema_version(con: duckdb.DuckDBPyConnection) -> int:
    """The store's applied schema version, 0 for an empty file."""
    exists = con.execute(
        "SELECT count(*) FROM information_schema.tables WHERE table_name = 'schema_version'"
    ).fetchall()[0][0]
    if not exists:
        return 0
    return con.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchall()[0][0]


def check_version(con: duckdb.DuckDBPyConnection, db_path: Path) -> None:
    """Refuse a file written by a newer radalign, or one that is not a radalign store."""
    version = schema_version(con)
    if version == 0:
        raise InputError(f"{db_path} is not a radalign database (no schema_version table)")
    if version > SCHEMA_VERSION:
        raise InputError(f"{db_path} has schema version {version}; this radalign knows "
                         f"up to {SCHEMA_VERSION}: upgrade radalign")


def migrate(con: duckdb.DuckDBPyConnection) -> int:
    """Apply every migration above the file's version, each in its own transaction."""
    current = schema_version(con)
    if current > SCHEMA_VERSION:
        raise InputError(f"database has schema version {current}; this radalign knows up "
                         f"to {SCHEMA_VERSION}: upgrade radalign")
    for version, sql in sqlfiles.migrations():
        if version <= current:
            continue
        con.execute("BEGIN TRANSACTION")
        try:
            con.execute(sql)
            con.execute("INSERT INTO schema_version VALUES (?, ?)", [version, utcnow()])
            con.execute("COMMIT")
        except Exception:
            con.execute("ROLLBACK")
            raise
        current = version
    return current


@contextlib.contextmanager
def transaction(con: duckdb.DuckDBPyConnection):
    """BEGIN ... COMMIT, rolling back on any exception (Ctrl-C included)."""
    con.execute("BEGIN TRANSACTION")
    try:
        yield con
    except BaseException:
        with contextlib.suppress(Exception):
            con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")


@contextlib.contextmanager
def interruptible(con: duckdb.DuckDBPyConnection):
    """Make Ctrl-C interrupt a running DuckDB query, then raise KeyboardInterrupt.

    DuckDB executes queries in C++ without returning to Python, so the default
    handler would only fire once the query ends; this one calls
    ``con.interrupt()`` first.  Only installable from the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        yield con
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum, frame):
        with contextlib.suppress(Exception):
            con.interrupt()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield con
    finally:
        signal.signal(signal.SIGINT, previous)
