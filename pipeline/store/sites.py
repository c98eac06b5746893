"""Radar sites: reading a sites file and storing it.

A sites file (CSV or Parquet) has ``radar_id, lat_deg, lon_deg, height_m``
(antenna position, WGS84, ellipsoidal height in metres) and optionally
``name, sac, sic`` (the ASTERIX data source identifier of the radar).
"""
from __future__ import annotations

import math
import unicodedata
from dataclasses import dataclass
from pathlib import Path

import duckdb

from pipeline.errors import InputError
from pipeline.store.db import utcnow

REQUIRED = ("radar_id", "lat_deg", "lon_deg", "height_m")


@dataclass(frozen=True)
class Site:
    radar_id: str
    lat_deg: float
    lon_deg: float
    height_m: float
    name: str | None = None
    sac: int | None = None
    sic: int | None = None


def read_sites(path: Path) -> list[Site]:
    """Read and validate a sites file; InputError names the file, row, column and value."""
    if not path.is_file():
        raise InputError(f"{path}: no such sites file")
    con = duckdb.connect()
    try:
        name = path.name.lower()
        if name.endswith((".parquet", ".pq")):
            rel = con.read_parquet(str(path))
        elif name.endswith((".csv", ".csv.gz")):
            # All text: ids stay as written ("012"), numbers are parsed below with a
            # message naming the row; a missing column is reported as such.
            rel = con.read_csv(str(path), header=True, all_varchar=True)
        else:
            raise InputError(f"{path}: unknown sites file type (expected .csv or .parquet)")
        for col in REQUIRED:
            if col not in rel.columns:
                raise InputError(f"{path}: missing required column '{col}'")
        cols = [c for c in ("radar_id", "lat_deg", "lon_deg", "height_m", "name", "sac", "sic")
                if c in rel.columns]
        rows = rel.select(*cols).fetchall()
    except duckdb.Error as exc:
        raise InputError(f"{path}: cannot read sites: {str(exc).splitlines()[0]}") from exc
    finally:
        con.close()
    sites, seen = [], set()
    for i, row in enumerate(rows, start=1):
        rec = dict(zip(cols, row))
        rid = normalise_id(rec["radar_id"])
        if rid is None:
            raise InputError(f"{path}: row {i}: column 'radar_id' is empty")
        if rid in seen:
            raise InputError(f"{path}: row {i}: radar_id '{rid}' appears twice")
        seen.add(rid)
        vals = {}
        for col, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 360), ("height_m", -500, 9000)):
            try:
                v = float(rec[col])
            except (TypeError, ValueError):
                raise InputError(f"{path}: row {i}: column '{col}' value {rec[col]!r} is not a number") from None
            if not math.isfinite(v) or not lo <= v <= hi:
                raise InputError(f"{path}: row {i}: column '{col}' value {rec[col]!r} is outside [{lo}, {hi}]")
            vals[col] = v
        ids = {col: _byte_id(path, i, col, rec.get(col)) for col in ("sac", "sic")}
        sites.append(Site(rid, vals["lat_deg"], vals["lon_deg"], vals["height_m"],
                          rec.get("name"), ids["sac"], ids["sic"]))
    if not sites:
        raise InputError(f"{path}: the sites file has no rows")
    return sites


def normalise_id(value) -> str | None:
    """An identifier as stored: text, Unicode NFC, trimmed of white space; None when empty.

    Plot archives get the same treatment in SQL (sql/store/ingest/canonical.sql),
    so "Ré" typed composed or with a combining accent is one radar.
    """
    if value is None:
        return None
    text = unicodedata.normalize("NFC", str(value)).strip()
    return text or None


def _byte_id(path: Path, row: int, col: str, value) -> int | None:
    """An ASTERIX SAC or SIC (an integer 0..255), or None when absent."""
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v == int(v) and 0 <= v <= 255):
        raise InputError(f"{path}: row {row}: column '{col}' value {value!r} is not an integer in [0, 255]")
    return int(v)


def store_sites(con: duckdb.DuckDBPyConnection, sites: list[Site], path: Path, *,
                update: bool = False) -> tuple[int, list[str]]:
    """Insert new sites, in the caller's transaction; (sites written, radar_ids that moved).

    A changed site is refused unless ``update``: stored plots were placed with
    the old one, and the caller must place them again (ingest_geometry).
    """
    stored = {r[0]: r[1:] for r in con.execute(
        "SELECT radar_id, lat_deg, lon_deg, height_m FROM sites").fetchall()}
    n, moved_ids = 0, []
    for s in sites:
        old = stored.get(s.radar_id)
        if old is not None:
            moved = (abs(old[0] - s.lat_deg) > 1e-9 or abs(old[1] - s.lon_deg) > 1e-9
                     or abs(old[2] - s.height_m) > 1e-3)
            if moved and not update:
                raise InputError(
                    f"{path}: radar '{s.radar_id}' site ({s.lat_deg}, {s.lon_deg}, {s.height_m} m) "
                    f"differs from the stored one ({old[0]}, {old[1]}, {old[2]} m); stored plots were "
                    f"placed with the stored site: use --update-sites to replace it")
            if moved:
                moved_ids.append(s.radar_id)
            con.execute("DELETE FROM sites WHERE radar_id = ?", [s.radar_id])
        con.execute("INSERT INTO sites VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    [s.radar_id, s.lat_deg, s.lon_deg, s.height_m, s.name, s.sac, s.sic, utcnow()])
        n += 1
    return n, moved_ids


def load_sites(con: duckdb.DuckDBPyConnection) -> list[Site]:
    """All stored sites, ordered by radar_id."""
    return [Site(*r) for r in con.execute(
        "SELECT radar_id, lat_deg, lon_deg, height_m, name, sac, sic FROM sites ORDER BY radar_id").fetchall()]
