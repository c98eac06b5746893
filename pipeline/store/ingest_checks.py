"""Ingest, the row rules: which values a sensor can produce, as settings.

The rules themselves are SQL (``sql/store/ingest/checked.sql``, first failing
rule names the row's reason in ``rejected_plots``); this module holds the
bounds they use (:class:`IngestBounds`) and hands them to the session as
variables, with the reason texts that name them.

Time stamps: TIMESTAMP WITH TIME ZONE values are converted to UTC; naive
TIMESTAMP values and text without an offset are taken as UTC; numbers are
seconds since 1970-01-01 UTC.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass

import duckdb

from pipeline.errors import InputError
from pipeline.store import sqlfiles

FT_M = 0.3048                     # metres per foot (exact, international foot)


@dataclass(frozen=True)
class IngestBounds:
    """Values outside these bounds are refused per row, with a reason naming the bound.

    Defaults hold for any surveillance radar: no SSR/PSR reaches 2,000 km; no
    archive predates 1990; no clock runs a day ahead; no aircraft flies
    below -1 km or above 30 km (the pressure bounds are the same heights in ISA
    feet, rounded outwards).
    """

    max_range_m: float = 2_000_000.0            # slant range (and, for lat/lon input, distance from the site)
    min_time: dt.datetime = dt.datetime(1990, 1, 1)   # UTC
    max_future_s: float = 86_400.0              # how far after the ingest's own clock a time may lie
    min_altitude_m: float = -1_000.0            # geometric height above the WGS84 ellipsoid
    max_altitude_m: float = 30_000.0
    min_pressure_altitude_ft: float = -3_300.0  # about -1 km in ISA
    max_pressure_altitude_ft: float = 98_500.0  # about 30 km in ISA

    def validate(self) -> "IngestBounds":
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "min_time" and not (isinstance(v, (int, float)) and v == v and abs(v) != float("inf")):
                raise InputError(f"ingest bound {f.name} = {v!r} is not a finite number")
        if self.max_range_m <= 0 or self.max_future_s < 0:
            raise InputError("ingest bounds max_range_m must be > 0 and max_future_s >= 0")
        if self.min_altitude_m >= self.max_altitude_m or self.min_pressure_altitude_ft >= self.max_pressure_altitude_ft:
            raise InputError("ingest bounds: each minimum must be below its maximum")
        return self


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
TIME_EXPRESSIONS = {k: v.replace("{seconds_expr}", _SECONDS_EXPR) for k, v in _TIME_EXPRESSIONS.items()}

# The only expressions that may stand for {radar_id_expr}/{aircraft_id_expr} in canonical.sql.
_ID_AS_GIVEN = "CAST({col} AS VARCHAR)"
_ID_NORMALISED = "nullif(trim(nfc_normalize(CAST({col} AS VARCHAR)), getvariable('radalign_blank')), '')"


def id_expressions(con: duckdb.DuckDBPyConnection, fmt: str) -> dict[str, str]:
    """{'radar_id_expr': ..., 'aircraft_id_expr': ...} for canonical.sql, reading src_raw.

    Identifiers are stored Unicode-normalised (NFC) and trimmed, so that one
    radar typed two ways is one radar.  For a Parquet or Arrow source the
    distinct values are looked at first (cheap: the columns are dictionary
    encoded) and a column already normal is kept as it is; a CSV source is
    normalised row by row (a second pass over the text would cost more).
    """
    if fmt == "csv":
        normal = (False, False)
    else:
        normal = con.execute(sqlfiles.load("store/ingest/ids_normal")).fetchall()[0]
    return {f"{col}_expr": (_ID_AS_GIVEN if ok else _ID_NORMALISED).replace("{col}", col)
            for col, ok in zip(("radar_id", "aircraft_id"), normal)}


# What str.strip() removes: identifiers are trimmed alike in SQL (plots) and in
# Python (sites), so a radar typed with a trailing blank is the same radar.
# (Listed, not computed at import; a test checks it against str.isspace.)
BLANK_CHARACTERS = ("\t\n\x0b\x0c\r\x1c\x1d\x1e\x1f \x85\xa0\u1680"
                    + "".join(chr(c) for c in range(0x2000, 0x200B)) + "\u2028\u2029\u202f\u205f\u3000")


def _g(x: float) -> str:
    return f"{x:.0f}" if float(x).is_integer() else f"{x:g}"


def set_rules(con: duckdb.DuckDBPyConnection, bounds: IngestBounds, now_utc: dt.datetime) -> None:
    """Bind the bounds (and the reason texts naming them) as session variables for checked.sql."""
    b = bounds.validate()
    # Parquet writers leave NaN out of a column's min/max statistics, and DuckDB
    # (2.0.1) trusts them: isnan(x) and x > bound fold to false before a row is
    # read, so a NaN among finite values would pass every rule.  The rules must
    # look at each value.
    con.execute("SET disabled_optimizers = 'statistics_propagation'")
    max_time = now_utc + dt.timedelta(seconds=b.max_future_s)
    values = {
        "radalign_blank": BLANK_CHARACTERS,
        "radalign_min_time": b.min_time,
        "radalign_max_time": max_time,
        "radalign_max_range_m": float(b.max_range_m),
        "radalign_min_altitude_m": float(b.min_altitude_m),
        "radalign_max_altitude_m": float(b.max_altitude_m),
        "radalign_min_pressure_ft": float(b.min_pressure_altitude_ft),
        "radalign_max_pressure_ft": float(b.max_pressure_altitude_ft),
        "radalign_reason_time_early": f"time before {b.min_time:%Y-%m-%d %H:%M:%S} (bound min_time)",
        "radalign_reason_time_late": (f"time more than {b.max_future_s:g} s after the ingest's clock, "
                                      f"after {max_time:%Y-%m-%d %H:%M:%S} (bound max_future_s)"),
        "radalign_reason_range": f"range_m above {_g(b.max_range_m)} m (bound max_range_m)",
        "radalign_reason_far": (f"lat_deg/lon_deg farther than {_g(b.max_range_m)} m from the radar "
                                f"(bound max_range_m)"),
        "radalign_reason_altitude": (f"altitude_m outside [{_g(b.min_altitude_m)}, {_g(b.max_altitude_m)}] m "
                                     f"(bounds min_altitude_m, max_altitude_m)"),
        "radalign_reason_pressure": (f"pressure_altitude_ft outside [{_g(b.min_pressure_altitude_ft)}, "
                                     f"{_g(b.max_pressure_altitude_ft)}] ft (bounds min_pressure_altitude_ft, "
                                     f"max_pressure_altitude_ft)"),
    }
    for name, value in values.items():
        # The name is one of the fixed names above; the value is bound.
        con.execute(f"SET VARIABLE {name} = ?", [value])
