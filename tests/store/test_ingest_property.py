"""Property test of ingest (issue 12, section 5): random small archives, hostile values.

Each example writes one or two small Parquet/CSV files (NaN, NULL, huge and
negative values, wrong types, empty strings, duplicate keys, Unicode ids) and
ingests them into a store that already holds a file.  Whatever the files
hold: no exception other than InputError; after an InputError the store is as
it was; otherwise every row read is stored or rejected with a reason, and the
tables agree with the summary.
"""
from __future__ import annotations

import datetime as dt
import math
import shutil
import tempfile
import unicodedata
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.errors import InputError
from pipeline.store.ingest import ingest

T0 = dt.datetime(2024, 3, 1, 12, 0, 0)
SITES = "radar_id,lat_deg,lon_deg,height_m\n1,50.0,4.0,100.0\nR\u00e9,51.0,5.5,50.0\n"

IDS = st.sampled_from(["1", " 1", "1 ", "2", "R\u00e9", "Re\u0301", "", "  ", None, "9", "\u00a0R\u00e9"])
AIRCRAFT = st.sampled_from(["A", "B", "A ", "", None, "Z\u00f6e", "Zo\u0308e", "\u4e2d"])
NUMBERS = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e15, -1e15, 5e4, 359.999, 360.0,
                     9000.0, 30_001.0, -1_001.0, 2_000_001.0, 1e-300, None]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-100, max_value=200_000))
TIMES = st.sampled_from([T0, T0 + dt.timedelta(seconds=1), T0 + dt.timedelta(seconds=1), dt.datetime(1, 1, 1),
                         dt.datetime(9999, 12, 31, 23, 59), dt.datetime(1989, 6, 1), None,
                         dt.datetime.now() + dt.timedelta(days=3)])
TEXT_JUNK = st.sampled_from(["abc", "", " ", "1e400", "NaN", "-0", "0x10", "1,5", "\u00bd", "FL350"])

COLUMN_SETS = [
    ("range_m", "azimuth_deg", "altitude_m"),
    ("range_m", "azimuth_deg", "pressure_altitude_ft"),
    ("range_m", "azimuth_deg", "altitude_m", "pressure_altitude_ft", "lat_deg", "lon_deg"),
    ("lat_deg", "lon_deg", "altitude_m"),
    ("lat_deg", "lon_deg", "pressure_altitude_ft"),
]


@st.composite
def archive(draw):
    """(format, columns {name: values}, wrong_type_column) for one small file."""
    n = draw(st.integers(min_value=0, max_value=8))
    numeric = draw(st.sampled_from(COLUMN_SETS))
    cols = {"radar_id": draw(st.lists(IDS, min_size=n, max_size=n)),
            "aircraft_id": draw(st.lists(AIRCRAFT, min_size=n, max_size=n)),
            "time": draw(st.lists(TIMES, min_size=n, max_size=n))}
    for name in numeric:
        cols[name] = draw(st.lists(NUMBERS, min_size=n, max_size=n))
    if "lat_deg" in cols and "range_m" not in cols:
        # Some plausible positions too, so that rows also get stored.
        cols["lat_deg"] = [draw(st.sampled_from([v, 50.3, 90.5, -91.0])) for v in cols["lat_deg"]]
        cols["lon_deg"] = [draw(st.sampled_from([v, 4.2, 361.0, -181.0])) for v in cols["lon_deg"]]
    wrong = draw(st.sampled_from([None, *numeric]))
    if wrong is not None:       # a text column where a number is expected
        cols[wrong] = [draw(st.one_of(TEXT_JUNK, st.just(str(v)))) if draw(st.booleans()) else None
                       for v in cols[wrong]]
    fmt = draw(st.sampled_from(["parquet", "csv"]))
    return fmt, cols


def write(path: Path, fmt: str, cols: dict) -> Path:
    if fmt == "parquet":
        arrays = {}
        for name, values in cols.items():
            if name == "time":
                arrays[name] = pa.array(values, pa.timestamp("us"))
            elif all(v is None or isinstance(v, float) for v in values):
                arrays[name] = pa.array(values, pa.float64())
            else:
                arrays[name] = pa.array([None if v is None else str(v) for v in values], pa.string())
        path = path.with_suffix(".parquet")
        pq.write_table(pa.table(arrays) if arrays else pa.table({}), path)
        return path
    path = path.with_suffix(".csv")
    n = len(cols["radar_id"])

    def cell(v):
        if v is None:
            return ""
        text = v.isoformat() if isinstance(v, dt.datetime) else repr(v) if isinstance(v, float) else str(v)
        return '"' + text.replace('"', '""') + '"'

    lines = [",".join(cols)] + [",".join(cell(cols[c][i]) for c in cols) for i in range(n)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def snapshot(db):
    con = duckdb.connect(str(db), read_only=True)
    try:
        return {t: con.execute(f"SELECT * FROM {t} ORDER BY ALL").fetchall()
                for t in ("plots", "rejected_plots", "ingested_files", "sites")}
    finally:
        con.close()


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A store holding one good file, copied for every example."""
    folder = tmp_path_factory.mktemp("template")
    (folder / "sites.csv").write_text(SITES, encoding="utf-8")
    good = write(folder / "good", "parquet", {
        "radar_id": ["1", "1"], "aircraft_id": ["A", "B"], "time": [T0, T0],
        "range_m": [5e4, 6e4], "azimuth_deg": [10.0, 20.0], "altitude_m": [9000.0, 9000.0]})
    ingest(folder / "store.duckdb", [str(good)], folder / "sites.csv")
    return folder


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(files=st.lists(archive(), min_size=1, max_size=2))
def test_random_archives_are_stored_or_rejected_never_half_written(template, files):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        db = tmp / "store.duckdb"
        shutil.copy(template / "store.duckdb", db)
        paths = [write(tmp / f"f{i}", fmt, cols) for i, (fmt, cols) in enumerate(files)]
        before = snapshot(db)
        try:
            summary = ingest(db, [str(p) for p in paths], template / "sites.csv")
        except InputError as exc:
            message = str(exc)
            assert "\n" not in message and any(str(p) in message for p in paths), message
            assert snapshot(db) == before
            return
        con = duckdb.connect(str(db), read_only=True)
        try:
            check_summary(lambda sql, params=None: con.execute(sql, params or []).fetchall(), summary, paths, files)
        finally:
            con.close()


def check_summary(query, summary, paths, files):
    assert len(summary.files) == len(paths)
    for res, (_, cols) in zip(summary.files, files):
        n = len(cols["radar_id"])
        if res.status == "already ingested":
            continue
        if res.status == "empty":
            assert n == 0
            continue
        assert res.status == "loaded"
        assert res.rows_read == n == res.rows_stored + res.rows_rejected
        assert sum(res.reasons.values()) == res.rows_rejected
        assert query("SELECT rows_read, rows_stored, rows_rejected FROM ingested_files WHERE file_id = ?",
                     [res.file_id]) == [(n, res.rows_stored, res.rows_rejected)]
        assert query("SELECT count(*) FROM plots WHERE file_id = ?", [res.file_id]) == [(res.rows_stored,)]
        assert dict(query("SELECT reason, count(*) FROM rejected_plots WHERE file_id = ? GROUP BY 1",
                          [res.file_id])) == res.reasons
        assert query("SELECT count(*) FROM rejected_plots WHERE file_id = ? AND (reason IS NULL OR "
                         "reason = '')", [res.file_id]) == [(0,)]
        assert query("SELECT count(*) = count(DISTINCT row_number) FROM rejected_plots WHERE file_id = ?",
                     [res.file_id]) == [(True,)]
    # The tables agree with ingested_files as a whole (the template's file included).
    assert query("SELECT (SELECT sum(rows_stored) FROM ingested_files), (SELECT count(*) FROM plots), "
                 "(SELECT sum(rows_rejected) FROM ingested_files), (SELECT count(*) FROM rejected_plots)") == \
        [(t := query("SELECT count(*) FROM plots")[0][0], t,
          r := query("SELECT count(*) FROM rejected_plots")[0][0], r)]
    # What is stored is what a sensor can produce, placed, with identifiers as one spelling.
    for radar, aircraft, rng, az, lat, lon, alt, pressure, time in query(
            "SELECT radar_id, aircraft_id, range_m, azimuth_deg, lat_deg, lon_deg, altitude_m, "
                "pressure_altitude_ft, time FROM plots"):
        assert radar in ("1", "R\u00e9")
        assert aircraft == unicodedata.normalize("NFC", aircraft).strip() != ""
        assert all(math.isfinite(v) for v in (rng, az, lat, lon))
        assert 0 < rng <= 2e6 and 0 <= az < 360 and abs(lat) <= 90 and -180 <= lon <= 180
        assert alt is not None or pressure is not None
        assert alt is None or -1000 <= alt <= 30000
        assert pressure is None or -3300 <= pressure <= 98500
        assert dt.datetime(1990, 1, 1) <= time <= dt.datetime.now() + dt.timedelta(days=1, minutes=5)
