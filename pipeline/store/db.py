"""The embedded DuckDB store: opening, schema migrations, locking, Ctrl-C.

DuckDB lets one process hold a file read-write, or any number of processes hold
it read-only.  Long computations therefore read through a read-only
connection and write their results in one short read-write transaction, so
that ad-hoc queries are answered while a nightly run is in progress.
"""
from __future__ import annotations

import contextlib
import datetime as dt
import os
import signal
import threading
import time
from pathlib import Path

import duckdb

from pipeline.store import DEFAULT_DB, sqlfiles
from pipeline.errors import InputError, StoreBusyError

# The newest migration shipped: derived from the files, so a new migration
# cannot be forgotten here.
SCHEMA_VERSION = sqlfiles.migrations()[-1][0]


def utcnow() -> dt.datetime:
    """Current UTC time as a naive datetime (the store keeps naive UTC TIMESTAMPs)."""
    return dt.datetime.now(dt.timezone.utc).replace(tzinfo=None)


def _is_lock_error(exc: Exception) -> bool:
    text = str(exc).lower()
    return "lock" in text and ("conflict" in text or "could not set lock" in text)


def connect(db_path: str | Path = DEFAULT_DB, *, read_only: bool = False,
            wait_s: float = 10.0, memory_limit: str | None = None,
            temp_directory: str | Path | None = None,
            config: dict | None = None) -> duckdb.DuckDBPyConnection:
    """Open the store, retrying while another process holds a conflicting lock.

    A read-write open creates the file (in the storage format of
    :func:`storage_version`) and applies pending migrations.  A read-only open
    of a file that does not exist is an :class:`InputError`.  Sessions always
    run in UTC.  ``config`` adds DuckDB options set when the database opens.
    """
    db_path = Path(db_path)
    if read_only and not db_path.exists():
        raise InputError(f"database {db_path} does not exist (run `radalign ingest` first)")
    config = dict(config or {})
    if not read_only and not db_path.exists():
        # Only a new file takes it: an existing file keeps the format it has.
        config["storage_compatibility_version"] = storage_version()
    if memory_limit:
        config["memory_limit"] = memory_limit
    if temp_directory:
        config["temp_directory"] = str(temp_directory)
    con = _open_retrying(db_path, read_only, config, wait_s)
    try:
        con.execute("SET TimeZone = 'UTC'")
        # Read once; a current store (every open but the first after an upgrade)
        # needs none of the migration files.
        version = schema_version(con)
        if read_only or version > SCHEMA_VERSION:
            _check_version(version, db_path)     # raises, naming the file, when it cannot be used
        elif version < SCHEMA_VERSION:
            _migrate_from(con, version)
    except BaseException:
        # Do not leave the file open (and locked) behind a refused open.
        con.close()
        raise
    return con


# A writer that finds the file held announces itself with a file beside the
# store; radalign readers do not open while one is there.  Without it, a few
# readers polling in a loop (scripts, `watch radalign sql ...`) always have one
# of them holding the file, and a run could never write its results.
WRITER_WAITING = ".writer-waiting."
_STALE_INTENT_S = 600.0


def _writer_waiting(db_path: Path) -> bool:
    """Whether a live radalign process is waiting to open ``db_path`` for writing."""
    for path in db_path.parent.glob(f"{db_path.name}{WRITER_WAITING}*"):
        pid = path.name.rsplit(".", 1)[-1]
        try:
            fresh = time.time() - path.stat().st_mtime < _STALE_INTENT_S
            os.kill(int(pid), 0)
        except PermissionError:
            pass                 # alive, another user's
        except (OSError, ValueError):
            fresh = False        # its process is gone (or the file went away meanwhile)
        if fresh:
            return True
        with contextlib.suppress(OSError):
            path.unlink()
    return False


def _open_retrying(db_path: Path, read_only: bool, config: dict, wait_s: float) -> duckdb.DuckDBPyConnection:
    """duckdb.connect, retried for ``wait_s`` seconds while another process holds a conflicting lock.

    Readers give way to a waiting writer (see WRITER_WAITING).
    """
    deadline = time.monotonic() + wait_s
    delay = 0.05
    intent: Path | None = None
    try:
        while True:
            if read_only and _writer_waiting(db_path):
                error = None
            else:
                try:
                    return duckdb.connect(str(db_path), read_only=read_only, config=config)
                except duckdb.Error as exc:
                    if not _is_lock_error(exc):
                        raise InputError(f"cannot open database {db_path}: {exc}") from exc
                    error = exc
            if time.monotonic() >= deadline:
                mode = "read" if read_only else "write"
                raise StoreBusyError(
                    f"database {db_path} is locked by another process; could not open it "
                    f"for {mode} within {wait_s:.0f} s (a run or ingest is writing; try again)"
                ) from error
            if not read_only:
                if intent is None:
                    intent = db_path.parent / f"{db_path.name}{WRITER_WAITING}{os.getpid()}"
                intent.touch()       # also keeps it fresh through a long wait
            time.sleep(delay)
            delay = min(delay * 2, 0.5 if read_only else 0.1)
    finally:
        if intent is not None:
            with contextlib.suppress(OSError):
                intent.unlink()


def schema_version(con: duckdb.DuckDBPyConnection) -> int:
    """The store's applied schema version, 0 for an empty file.

    duckdb_tables() rather than information_schema, whose views cost ~30 ms of
    CPU (a tenth of a second of wall on a loaded machine) of every open.  (Not
    a query of the table that catches its absence: DuckDB would then look for
    a Python variable of that name to scan.)
    """
    exists = con.execute("SELECT count(*) FROM duckdb_tables() "
                         "WHERE database_name = current_database() AND schema_name = 'main' "
                         "AND table_name = 'schema_version'").fetchall()[0][0]
    if not exists:
        return 0
    return con.execute("SELECT coalesce(max(version), 0) FROM main.schema_version").fetchall()[0][0]


def check_version(con: duckdb.DuckDBPyConnection, db_path: Path) -> None:
    """Refuse a file written by a newer radalign, or one that is not a radalign store."""
    _check_version(schema_version(con), db_path)


def _check_version(version: int, db_path: Path) -> None:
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
    return _migrate_from(con, current)


def _migrate_from(con: duckdb.DuckDBPyConnection, current: int) -> int:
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


# ---------------------------------------------------------------- storage format

# New stores are written in the storage format of the oldest DuckDB that reads
# every table and view radalign creates: DuckDB 1.4 LTS, what most clients
# (DuckDB CLI, DBeaver, R, Java) ship.  "latest" writes the running DuckDB's
# own format, which older clients cannot open.  benchmarks/check_duckdb14.py
# proves a store opens in 1.4.
DEFAULT_STORAGE_VERSION = "v1.4.0"
STORAGE_VERSION_ENV = "RADALIGN_STORAGE_VERSION"

# The storage version number in a file's header, and the DuckDB release line
# that introduced it (DuckDB 1.4 reads 64-67); larger numbers need a newer DuckDB.
STORAGE_NUMBERS = {64: "v1.0", 65: "v1.2", 66: "v1.3", 67: "v1.4"}


def storage_version() -> str:
    """The storage format new stores are created in: $RADALIGN_STORAGE_VERSION, else v1.4.0."""
    value = os.environ.get(STORAGE_VERSION_ENV, "").strip() or DEFAULT_STORAGE_VERSION
    parts = value[1:].split(".") if value.startswith("v") else []
    if value != "latest" and not (len(parts) == 3 and all(p.isdigit() for p in parts)):
        raise InputError(f"{STORAGE_VERSION_ENV}={value!r}: expected a DuckDB version such as "
                         f"v1.4.0, or latest")
    return value


class StorageFormat:
    """What a DuckDB file's header says: its storage version number and the library that created it."""

    def __init__(self, version_number: int, created_by: str):
        self.version_number = version_number
        self.created_by = created_by

    @property
    def readable_by(self) -> str:
        """The oldest DuckDB release line that opens the file, e.g. "v1.4" (or "newer than v1.4")."""
        if self.version_number in STORAGE_NUMBERS:
            return STORAGE_NUMBERS[self.version_number]
        newest = max(STORAGE_NUMBERS)
        if self.version_number > newest:
            return f"newer than {STORAGE_NUMBERS[newest]} ({self.created_by} or later)"
        return f"older than {STORAGE_NUMBERS[min(STORAGE_NUMBERS)]}"

    def __str__(self) -> str:
        return (f"storage version {self.version_number} (readable by DuckDB {self.readable_by} and later; "
                f"file created by DuckDB {self.created_by})")


def storage_format(db_path: str | Path) -> StorageFormat:
    """Read the storage version from a DuckDB file's main header (works while another process has it open).

    Layout: 8-byte checksum, magic ``DUCK``, the version number (uint64, little
    endian), four uint64 flags, then the creating library's version text (32 bytes).
    """
    db_path = Path(db_path)
    try:
        with open(db_path, "rb") as fh:
            head = fh.read(84)
    except OSError as exc:
        raise InputError(f"cannot read {db_path}: {exc.strerror}") from None
    if len(head) < 84 or head[8:12] != b"DUCK":
        raise InputError(f"{db_path} is not a DuckDB database file")
    number = int.from_bytes(head[12:20], "little")
    created_by = head[52:84].split(b"\0", 1)[0].decode("ascii", "replace") or "unknown"
    return StorageFormat(number, created_by)
