"""Ingest stage: plot archives and radar sites into the store.

Entry point: :func:`ingest`.  Each file is loaded in one transaction and
recorded in ``ingested_files`` with its SHA-256; loading the same content again
adds nothing.  Every refused row lands in ``rejected_plots`` with a reason.  A
file that cannot be read at all (unknown type, unreadable, a required column
missing) raises :class:`InputError` before anything is written.

Time stamps: TIMESTAMP WITH TIME ZONE values are converted to UTC; naive
TIMESTAMP values and text without an offset are taken as UTC; numbers are
seconds since 1970-01-01 UTC.
"""
from __future__ import annotations

import contextlib
import datetime as dt
import glob
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import duckdb
import numpy as np
import pyarrow as pa

from pipeline import geodesy
from pipeline.store import sites as sites_mod
from pipeline.store import sqlfiles
from pipeline.errors import InputError
from pipeline.store.db import connect, interruptible, transaction, utcnow

TABULAR_SUFFIXES = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv", ".csv.gz": "csv"}

# Every contract column, with the type an absent one gets.
CONTRACT_COLUMNS = {
    "radar_id": "VARCHAR", "aircraft_id": "VARCHAR", "time": "TIMESTAMP",
    "range_m": "DOUBLE", "azimuth_deg": "DOUBLE", "altitude_m": "DOUBLE",
    "lat_deg": "DOUBLE", "lon_deg": "DOUBLE",
    "associable": "BOOLEAN", "mode_3a": "VARCHAR", "track_number": "INTEGER",
    "report_type": "VARCHAR",
}

# The only expressions that may stand for {time_expr} in sql/store/ingest/canonical.sql.
_TIME_EXPRESSIONS = {
    "timestamp": "CAST(time AS TIMESTAMP)",
    "timestamptz": "CAST(time AS TIMESTAMP)",  # the session is UTC
    "number": "{seconds_expr}",
    "text": "coalesce(CAST(TRY_CAST(time AS TIMESTAMPTZ) AS TIMESTAMP), {seconds_expr})",
}
# Seconds since 1970 -> TIMESTAMP; NULL (refused as "not a time") for NaN, infinities
# and values outside years 1..9999, which would otherwise abort the whole file.
_SECONDS_EXPR = ("CASE WHEN TRY_CAST(time AS DOUBLE) BETWEEN -62135596800.0 AND 253402300799.0 "
                 "THEN make_timestamp(TRY_CAST(round(TRY_CAST(time AS DOUBLE) * 1e6) AS BIGINT)) END")
_TIME_EXPRESSIONS = {k: v.replace("{seconds_expr}", _SECONDS_EXPR) for k, v in _TIME_EXPRESSIONS.items()}

@dataclass
class FileResult:
    """What happened to one input file."""

    path: str
    status: str                  # "loaded" or "already ingested"
    format: str
    file_id: int | None = None
    rows_read: int = 0
    rows_stored: int = 0
    rows_rejected: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    notes: dict[str, int] = field(default_factory=dict)   # e.g. skipped ASTERIX blocks
    adsb_stored: int = 0                                  # CAT021 reports of a recording stored in adsb_reports
    adsb_reasons: dict[str, int] = field(default_factory=dict)  # ... and refused, by reason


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


def _open_tabular(con: duckdb.DuckDBPyConnection, path: Path, fmt: str) -> duckdb.DuckDBPyRelation:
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
        raise InputError(f"{path}: cannot read as {fmt}: {str(exc).splitlines()[0]}") from exc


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


def check_columns(path: Path, columns: list[str], types: list[str], *, asterix: bool = False) -> str:
    """Raise InputError naming the file and column if the file cannot be ingested.

    Returns the kind of its time column.
    """
    cols = dict(zip(columns, (str(t) for t in types)))
    required = ["radar_id", "time", "altitude_m"] + ([] if asterix else ["aircraft_id"])
    for name in required:
        if name not in cols:
            raise InputError(f"{path}: missing required column '{name}'")
    has_polar = "range_m" in cols or "azimuth_deg" in cols
    has_geo = "lat_deg" in cols or "lon_deg" in cols
    if not has_polar and not has_geo:
        raise InputError(f"{path}: missing position columns: need 'range_m' and 'azimuth_deg' "
                         f"(polar form) or 'lat_deg' and 'lon_deg' (geographic form)")
    for a, b in (("range_m", "azimuth_deg"), ("azimuth_deg", "range_m"),
                 ("lat_deg", "lon_deg"), ("lon_deg", "lat_deg")):
        if a in cols and b not in cols:
            raise InputError(f"{path}: column '{a}' is present but '{b}' is missing")
    try:
        return _time_kind(cols["time"])
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _complete_relation(rel: duckdb.DuckDBPyRelation, has_row_number: bool) -> duckdb.DuckDBPyRelation:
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


def _fill_position(use_polar, site_lat, site_lon, site_h, rng, az, alt, lat, lon) -> pa.StructArray:
    """Arrow UDF body: both position forms for a batch of good rows.

    Where the polar form is present it places the plot (geographic values the
    file gave too are kept); otherwise polar is computed from lat/lon.
    """
    polar = use_polar.to_numpy(zero_copy_only=False).astype(bool)
    slat, slon, sh = (a.to_numpy(zero_copy_only=False) for a in (site_lat, site_lon, site_h))
    h = alt.to_numpy(zero_copy_only=False)
    rng, az, lat, lon = (np.array(a.to_numpy(zero_copy_only=False), dtype=float)
                         for a in (rng, az, lat, lon))
    need = polar & (np.isnan(lat) | np.isnan(lon))
    if need.any():
        la, lo, _ = geodesy.polar_to_geodetic(slat[need], slon[need], sh[need], rng[need], az[need], h[need])
        lat[need], lon[need] = la, lo
    geo = ~polar
    if geo.any():
        r, a, _ = geodesy.geodetic_to_polar(slat[geo], slon[geo], sh[geo], lat[geo], lon[geo], h[geo])
        rng[geo], az[geo] = r, a
    lon = np.where(lon > 180.0, lon - 360.0, lon)
    return pa.StructArray.from_arrays([pa.array(rng), pa.array(az), pa.array(lat), pa.array(lon)],
                                      names=["range_m", "azimuth_deg", "lat_deg", "lon_deg"])


def _register_udfs(con: duckdb.DuckDBPyConnection) -> None:
    from duckdb.sqltypes import BOOLEAN, DOUBLE
    out = duckdb.struct_type({"range_m": DOUBLE, "azimuth_deg": DOUBLE, "lat_deg": DOUBLE, "lon_deg": DOUBLE})
    con.create_function("radalign_fill_position", _fill_position,
                        [BOOLEAN] + [DOUBLE] * 8, out, type="arrow", null_handling="special",
                        side_effects=False)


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
    """Load one prepared source in the caller's transaction."""
    con.register("src_raw", source)
    try:
        con.execute(sqlfiles.load("store/ingest/canonical").replace("{time_expr}", _TIME_EXPRESSIONS[time_kind]))
        con.execute(sqlfiles.load("store/ingest/checked"))
        rows_read, rows_good, tmin, tmax, complete = con.execute(sqlfiles.load("store/ingest/summary")).fetchall()[0]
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
        con.execute(sqlfiles.load(insert).replace("{order_by}", order_by), {"file_id": file_id})
        reasons = dict(con.execute(
            "SELECT reason, count(*) FROM rejected_plots WHERE file_id = ? GROUP BY reason ORDER BY 2 DESC",
            [file_id]).fetchall()) if any_rejected else {}
        rejected = sum(reasons.values())
        stored = rows_read - rejected
        con.execute("INSERT INTO ingested_files VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    [file_id, str(path), path.stat().st_size, digest, fmt, rows_read, stored,
                     rejected, utcnow()])
    except (duckdb.ConversionException, duckdb.InvalidInputException, duckdb.IOException) as exc:
        # The file's data, not its header, is unreadable (e.g. a damaged page).
        raise InputError(f"{path}: cannot read as {fmt}: {str(exc).splitlines()[0]}") from exc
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
        rel = _open_tabular(con, path, fmt)
        has_rn = fmt == "parquet"
        if fmt == "csv":
            rel = rel.select(duckdb.StarExpression(),
                             duckdb.SQLExpression("row_number() OVER ()").alias("row_number"))
    kind = check_columns(path, rel.columns, rel.types, asterix=(fmt == "asterix"))
    return _complete_relation(rel, has_rn), kind, notes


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
           on_file: Callable[[FileResult], None] | None = None) -> IngestSummary:
    """Load plot archives (and the radar sites) into the store at ``db_path``.

    All files are checked before any is loaded, so a bad file among many
    writes nothing.  Returns what each file contributed.
    """
    paths = expand_paths(patterns)
    formats = [file_format(p) for p in paths]
    site_rows = sites_mod.read_sites(Path(sites_path)) if sites_path else None
    con = connect(db_path)
    try:
        _register_udfs(con)
        with interruptible(con):
            # Check every file first: nothing (not even the sites) is written if any
            # cannot be read.
            for path, fmt in zip(paths, formats):
                if fmt != "asterix":
                    _prepare(con, path, fmt, date)
                else:
                    _check_asterix(path, date)
            n_sites = 0
            if site_rows is not None:
                n_sites = sites_mod.store_sites(con, site_rows, Path(sites_path), update=update_sites)
            if con.execute("SELECT count(*) FROM sites").fetchall()[0][0] == 0:
                raise InputError("no radar sites are stored yet: give --sites SITES")
            results = []
            digests = [sha256_of(p) for p in paths]
            known: dict[str, int] = {}          # content hash -> file_id, stored or loaded now
            for digest in set(digests):
                rows = con.execute("SELECT file_id FROM ingested_files WHERE content_sha256 = ?",
                                   [digest]).fetchall()
                if rows:
                    known[digest] = rows[0][0]
            first_of = {}
            for path, fmt, digest in zip(paths, formats, digests):
                if fmt == "asterix" and digest not in known:
                    first_of.setdefault(digest, path)
            decoded = _decode_asterix(con, list(first_of.values()), date)
            for path, fmt, digest in zip(paths, formats, digests):
                if digest in known:
                    res = FileResult(str(path), "already ingested", fmt, known[digest])
                else:
                    result = decoded.pop(path, None)
                    source, kind, notes = _prepare(con, path, fmt, date, result)
                    with transaction(con):
                        res = _load_one(con, path, fmt, source, kind, digest, notes)
                        if result is not None and result.adsb is not None and result.adsb.num_rows:
                            # CAT021 records of the recording: ADS-B reports, same file and transaction
                            from pipeline.store import adsb
                            _, res.adsb_stored, res.adsb_reasons = adsb.load_adsb(
                                con, result.adsb, "timestamptz", res.file_id)
                    known[digest] = res.file_id
                results.append(res)
                if on_file:
                    on_file(res)
            return IngestSummary(results, n_sites)
    finally:
        con.close()
