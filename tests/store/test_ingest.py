"""Tests of the ingest stage (pipeline.store.ingest, pipeline.store.sites) on real small files."""
from __future__ import annotations

import datetime as dt
import math
import shutil

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pipeline import geodesy
from pipeline.cli import app
from pipeline.errors import InputError
from pipeline.store.ingest import ingest
from conftest import query

T0 = dt.datetime(2024, 3, 1, 12, 0, 0)
SITES = {"1": (50.0, 4.0, 100.0), "2": (51.0, 5.5, 50.0), "3": (49.5, 3.0, 800.0)}

PLOT_TYPES = {
    "radar_id": pa.string(), "aircraft_id": pa.string(), "time": pa.timestamp("us"),
    "range_m": pa.float64(), "azimuth_deg": pa.float64(), "altitude_m": pa.float64(),
    "lat_deg": pa.float64(), "lon_deg": pa.float64(),
}


# ----------------------------------------------------------------------------------------
# helpers

@pytest.fixture
def sites_csv(tmp_path):
    path = tmp_path / "sites.csv"
    lines = ["radar_id,lat_deg,lon_deg,height_m,name"]
    lines += [f"{rid},{lat},{lon},{h},site {rid}" for rid, (lat, lon, h) in SITES.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def db(tmp_path):
    return tmp_path / "store.duckdb"


def good_rows(n, radar="1", start=T0, prefix="AC", polar=True, geo=False):
    """n valid plots of one radar, distinct keys, 20..200 km out, FL300."""
    rows = []
    for i in range(n):
        row = {"radar_id": radar, "aircraft_id": f"{prefix}{i:04d}",
               "time": start + dt.timedelta(seconds=i), "altitude_m": 9000.0 + 10.0 * i}
        r, az = 20e3 + 3e3 * (i % 60), (37.0 * i + 0.5) % 360.0
        if polar:
            row["range_m"], row["azimuth_deg"] = r, az
        if geo:
            lat, lon, _ = geodesy.polar_to_geodetic(*SITES[radar], r, az, row["altitude_m"])
            row["lat_deg"], row["lon_deg"] = float(lat), float(lon)
        rows.append(row)
    return rows


def write_parquet(path, rows, types=None):
    types = {**PLOT_TYPES, **(types or {})}
    cols = list(dict.fromkeys(k for r in rows for k in r))
    table = pa.table({c: pa.array([r.get(c) for r in rows], type=types.get(c)) for c in cols})
    pq.write_table(table, path)
    return path


def write_csv(path, header, lines):
    path.write_text(",".join(header) + "\n" + "".join(line + "\n" for line in lines))
    return path



def counts(db):
    if not db.exists():
        return {"plots": 0, "rejected_plots": 0, "ingested_files": 0, "sites": 0}
    return {t: query(db, f"SELECT count(*) FROM {t}")[0][0]
            for t in ("plots", "rejected_plots", "ingested_files", "sites")}


def rejected(db):
    """{row_number: reason} of everything rejected."""
    return {rn: reason for rn, reason in query(db, "SELECT row_number, reason FROM rejected_plots")}


# ----------------------------------------------------------------------------------------
# validation rules, one real bad row each

R_NULL_RADAR = "radar_id is null or empty"
R_NO_SITE = "radar_id not in sites"
R_NULL_AIRCRAFT = "aircraft_id is null or empty"
R_TIME = "time is null or not a time"
R_ALT = "no height: altitude_m and pressure_altitude_ft are null or NaN"
R_RANGE = "range_m is null or NaN"
R_RANGE_LE0 = "range_m <= 0"
R_AZ = "azimuth_deg is null or NaN"
R_AZ_RANGE = "azimuth_deg outside [0, 360)"
R_SHORT = "range_m shorter than the height difference"
R_NO_POS = "no position: range_m/azimuth_deg and lat_deg are null or NaN"
R_DUP_FILE = "duplicate plot in file (radar, aircraft, time)"
R_DUP_STORED = "duplicate of a stored plot (radar, aircraft, time)"
R_LAT = "lat_deg outside [-90, 90]"
R_LON_NULL = "lon_deg is null or NaN"
R_LON = "lon_deg outside [-180, 360]"


def test_polar_file_bad_rows_are_rejected_with_their_reason(tmp_path, db, sites_csv):
    rows = good_rows(20)
    bad = [
        ({"radar_id": None}, R_NULL_RADAR),
        ({"radar_id": "9"}, R_NO_SITE),
        ({"aircraft_id": None}, R_NULL_AIRCRAFT),
        ({"time": None}, R_TIME),
        ({"altitude_m": float("nan")}, R_ALT),
        ({"altitude_m": None}, R_ALT),
        ({"range_m": float("nan")}, R_RANGE),
        ({"range_m": None}, R_RANGE),
        ({"range_m": 0.0}, R_RANGE_LE0),
        ({"range_m": -5.0}, R_RANGE_LE0),
        ({"azimuth_deg": float("nan")}, R_AZ),
        ({"azimuth_deg": None}, R_AZ),
        ({"azimuth_deg": 360.0}, R_AZ_RANGE),
        ({"azimuth_deg": -0.1}, R_AZ_RANGE),
        ({"range_m": 500.0, "altitude_m": 9000.0}, R_SHORT),
        ({"range_m": None, "azimuth_deg": None}, R_NO_POS),
    ]
    expected = {}
    for k, (change, reason) in enumerate(bad):
        row = {**good_rows(1, prefix=f"BAD{k}-")[0], **change}
        rows.append(row)
        expected[len(rows)] = reason
    # Azimuth just below 360 and exactly 0 are valid.
    rows.append({**good_rows(1, prefix="EDGE-A")[0], "azimuth_deg": float(np.nextafter(360.0, 0.0))})
    rows.append({**good_rows(1, prefix="EDGE-B")[0], "azimuth_deg": 0.0})
    # In-file duplicates of rows 3 and 5: the first one is kept, the later ones refused.
    rows.append(dict(rows[2], range_m=99e3))
    expected[len(rows)] = R_DUP_FILE
    rows.append(dict(rows[4]))
    expected[len(rows)] = R_DUP_FILE
    rows.append(dict(rows[4], azimuth_deg=1.0))
    expected[len(rows)] = R_DUP_FILE
    path = write_parquet(tmp_path / "plots.parquet", rows)

    summary = ingest(db, [str(path)], sites_csv)

    assert rejected(db) == expected
    n_good = len(rows) - len(expected)
    assert counts(db)["plots"] == n_good == 22
    res = summary.files[0]
    assert (res.status, res.rows_read, res.rows_stored, res.rows_rejected) == ("loaded", len(rows), n_good, len(expected))
    want = {}
    for reason in expected.values():
        want[reason] = want.get(reason, 0) + 1
    assert res.reasons == want
    assert summary.reasons() == want
    assert want[R_DUP_FILE] == 3 and want[R_ALT] == 2
    assert query(db, "SELECT rows_read, rows_stored, rows_rejected FROM ingested_files") == [
        (len(rows), n_good, len(expected))]
    # The first of the duplicated rows is the one stored, with its own values.
    assert query(db, "SELECT range_m FROM plots WHERE aircraft_id = ?", [rows[2]["aircraft_id"]]) == [
        (rows[2]["range_m"],)]
    # A refused row keeps its values for inspection.
    got = query(db, "SELECT radar_id, aircraft_id, azimuth_deg, range_m FROM rejected_plots WHERE row_number = ?",
                [21 + 12])
    assert got == [("1", "BAD12-0000", 360.0, rows[32]["range_m"])]


def test_geographic_file_bad_rows(tmp_path, db, sites_csv):
    rows = good_rows(10, polar=False, geo=True)
    bad = [({"lat_deg": 95.0}, R_LAT), ({"lat_deg": -90.5}, R_LAT), ({"lat_deg": float("nan")}, R_NO_POS),
           ({"lat_deg": None}, R_NO_POS), ({"lon_deg": None}, R_LON_NULL), ({"lon_deg": 400.0}, R_LON),
           ({"lon_deg": -180.5}, R_LON)]
    expected = {}
    for k, (change, reason) in enumerate(bad):
        rows.append({**good_rows(1, prefix=f"BAD{k}-", polar=False, geo=True)[0], **change})
        expected[len(rows)] = reason
    path = write_parquet(tmp_path / "geo.parquet", rows)
    summary = ingest(db, [str(path)], sites_csv)
    assert rejected(db) == expected
    assert counts(db)["plots"] == 10
    assert summary.files[0].reasons == {R_LAT: 2, R_NO_POS: 2, R_LON_NULL: 1, R_LON: 2}


def test_csv_bad_text_values(tmp_path, db, sites_csv):
    header = ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m"]
    lines = [
        "1,012345,2024-03-01T12:00:00Z,100000,45.5,10000",
        "1,A1,not a time,100000,45.5,10000",
        "1,A2,2024-03-01T12:00:02Z,abc,45.5,10000",
        "1,A3,2024-03-01T12:00:03Z,100000,45.5,",
        "1,A4,2024-03-01 12:00:04,100000,361,10000",
        "1,A5,2024-13-45T99:00:00Z,100000,45.5,10000",
        "2,A6,2024-03-01T12:00:06Z,100000,45.5,10000",
    ]
    path = write_csv(tmp_path / "plots.csv", header, lines)
    summary = ingest(db, [str(path)], sites_csv)
    assert rejected(db) == {2: R_TIME, 3: "range_m is not a number", 4: R_ALT, 5: R_AZ_RANGE, 6: R_TIME}
    assert summary.files[0].rows_stored == 2
    assert query(db, "SELECT time_text FROM rejected_plots WHERE row_number = 2") == [("not a time",)]
    assert query(db, "SELECT aircraft_id FROM plots ORDER BY time") == [("012345",), ("A6",)]


def test_csv_bad_value_far_down_the_file_is_a_rejected_row(tmp_path, db, sites_csv):
    """Beyond what a type sniffer samples: still a refused row, not an aborted file."""
    header = ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m"]
    lines = [f"1,A{i},{1709294400 + i},{20000 + i},{i % 360},9000" for i in range(30000)]
    lines.append("1,LATE1,soon,20000,10,9000")
    lines.append("1,LATE2,1709394400,far,10,9000")
    path = write_csv(tmp_path / "long.csv", header, lines)
    summary = ingest(db, [str(path)], sites_csv)
    assert summary.files[0].reasons == {R_TIME: 1, "range_m is not a number": 1}
    assert counts(db)["plots"] == 30000
    assert rejected(db) == {30001: R_TIME, 30002: "range_m is not a number"}


def test_double_time_nan_and_out_of_range_are_rejected(tmp_path, db, sites_csv):
    rows = good_rows(4)
    secs = [(r["time"] - dt.datetime(1970, 1, 1)).total_seconds() for r in rows]
    secs[1], secs[2], secs[3] = float("nan"), float("inf"), 1e300
    for r, s in zip(rows, secs):
        r["time"] = s
    path = write_parquet(tmp_path / "t.parquet", rows, {"time": pa.float64()})
    summary = ingest(db, [str(path)], sites_csv)
    assert rejected(db) == {2: R_TIME, 3: R_TIME, 4: R_TIME}
    assert summary.files[0].rows_stored == 1
    assert query(db, "SELECT time FROM plots") == [(T0,)]


def test_duplicate_of_a_stored_plot(tmp_path, db, sites_csv):
    first = good_rows(5)
    ingest(db, [str(write_parquet(tmp_path / "a.parquet", first))], sites_csv)
    # A later file repeats plot 2 (twice) and plot 4 with other values, and adds new ones.
    second = good_rows(3, prefix="NEW")
    second += [dict(first[1], range_m=77e3), dict(first[1]), dict(first[3], azimuth_deg=3.0)]
    summary = ingest(db, [str(write_parquet(tmp_path / "b.parquet", second))])
    res = summary.files[0]
    assert res.reasons == {R_DUP_STORED: 3}
    assert (res.rows_stored, res.rows_rejected) == (3, 3)
    fid = res.file_id
    assert query(db, "SELECT row_number, reason FROM rejected_plots WHERE file_id = ? ORDER BY 1", [fid]) == [
        (4, R_DUP_STORED), (5, R_DUP_STORED), (6, R_DUP_STORED)]
    assert counts(db)["plots"] == 8
    # Every key is stored once, with the first file's values.
    assert query(db, "SELECT count(*) FROM (SELECT DISTINCT radar_id, aircraft_id, time FROM plots)") == [(8,)]
    assert query(db, "SELECT range_m, file_id FROM plots WHERE aircraft_id = ?", [first[1]["aircraft_id"]]) == [
        (first[1]["range_m"], 1)]
    # The same key on another radar, or at another time, is not a duplicate.
    third = [dict(first[0], radar_id="2"), dict(first[0], time=first[0]["time"] + dt.timedelta(microseconds=1))]
    res = ingest(db, [str(write_parquet(tmp_path / "c.parquet", third))]).files[0]
    assert (res.rows_stored, res.rows_rejected) == (2, 0)


def test_refused_row_sharing_a_key_is_no_duplicate(tmp_path, db, sites_csv):
    rows = good_rows(4)
    rows.append(dict(rows[1], azimuth_deg=400.0))        # same key as row 2, refused for its azimuth
    rows.append(dict(rows[2], time=None))                 # no time: no key at all
    summary = ingest(db, [str(write_parquet(tmp_path / "p.parquet", rows))], sites_csv)
    assert rejected(db) == {5: R_AZ_RANGE, 6: R_TIME}
    assert summary.files[0].rows_stored == 4
    assert query(db, "SELECT azimuth_deg FROM plots WHERE aircraft_id = ?", [rows[1]["aircraft_id"]]) == [
        (rows[1]["azimuth_deg"],)]


def test_non_associable_plots_are_not_duplicates(tmp_path, db, sites_csv):
    rows = good_rows(3)
    for r in rows:
        r["aircraft_id"], r["associable"] = None, False
        r["time"] = T0                                    # same radar and time, no identity
    summary = ingest(db, [str(write_parquet(tmp_path / "p.parquet", rows, {"associable": pa.bool_()}))],
                     sites_csv)
    assert summary.files[0].rows_stored == 3 and summary.rows_rejected == 0
    assert query(db, "SELECT count(*) FROM plots WHERE NOT associable AND aircraft_id IS NULL") == [(3,)]


# ----------------------------------------------------------------------------------------
# files that cannot be ingested: InputError, nothing written

def _bad_missing_column(tmp_path):
    rows = [{k: v for k, v in r.items() if k != "altitude_m"} for r in good_rows(3)]
    return write_parquet(tmp_path / "no_alt.parquet", rows), ["no_alt.parquet", "altitude_m"]


def _bad_missing_column_csv(tmp_path):
    path = write_csv(tmp_path / "no_aircraft.csv", ["radar_id", "time", "range_m", "azimuth_deg", "altitude_m"],
                     ["1,2024-03-01T12:00:00Z,1000,1,100"])
    return path, ["no_aircraft.csv", "aircraft_id"]


def _bad_garbage(tmp_path):
    path = tmp_path / "garbage.parquet"
    path.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
    return path, ["garbage.parquet"]


def _bad_unknown_type(tmp_path):
    path = tmp_path / "plots.txt"
    path.write_text("radar_id,aircraft_id,time,range_m,azimuth_deg,altitude_m\n")
    return path, ["plots.txt", "unknown file type"]


def _bad_half_position(tmp_path):
    rows = [{k: v for k, v in r.items() if k != "azimuth_deg"} for r in good_rows(3)]
    return write_parquet(tmp_path / "half.parquet", rows), ["half.parquet", "azimuth_deg"]


BAD_FILES = [_bad_missing_column, _bad_missing_column_csv, _bad_garbage, _bad_unknown_type, _bad_half_position]


@pytest.mark.parametrize("make_bad", BAD_FILES, ids=lambda f: f.__name__[5:])
@pytest.mark.parametrize("position", ["alone", "second", "first-of-three"])
def test_bad_file_raises_input_error_and_writes_nothing(tmp_path, db, sites_csv, make_bad, position):
    # Something already stored, to see it unchanged.
    ingest(db, [str(write_parquet(tmp_path / "old.parquet", good_rows(4)))], sites_csv)
    before = counts(db)
    site_rows_before = query(db, "SELECT * FROM sites ORDER BY radar_id")
    bad, words = make_bad(tmp_path)
    good1 = write_parquet(tmp_path / "new1.parquet", good_rows(5, prefix="N1-") + [dict(good_rows(1)[0], range_m=-1.0)])
    good2 = write_parquet(tmp_path / "new2.parquet", good_rows(5, prefix="N2-"))
    files = {"alone": [bad], "second": [good1, bad], "first-of-three": [bad, good1, good2]}[position]
    # A changed sites file in the same call must not be stored either.
    moved = tmp_path / "sites2.csv"
    moved.write_text("radar_id,lat_deg,lon_deg,height_m\n4,10,10,10\n")
    with pytest.raises(InputError) as err:
        ingest(db, [str(p) for p in files], moved)
    for word in words:
        assert word in str(err.value)
    assert counts(db) == before
    assert query(db, "SELECT * FROM sites ORDER BY radar_id") == site_rows_before


def test_bad_file_in_a_fresh_store_writes_nothing(tmp_path, db, sites_csv):
    bad, _ = _bad_missing_column(tmp_path)
    with pytest.raises(InputError, match="no_alt.parquet.*altitude_m"):
        ingest(db, [str(bad)], sites_csv)
    assert counts(db) == {"plots": 0, "rejected_plots": 0, "ingested_files": 0, "sites": 0}


def test_value_that_is_no_boolean_is_a_rejected_row(tmp_path, db, sites_csv):
    # 'maybe' is no boolean: refused with its reason, never silently taken as true.
    header = ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m", "associable"]
    path = write_csv(tmp_path / "assoc.csv", header, ["1,A,2024-03-01T12:00:00Z,1000,1,100,true",
                                                      "1,B,2024-03-01T12:00:01Z,1000,1,100,maybe"])
    first = write_parquet(tmp_path / "first.parquet", good_rows(3))
    ingest(db, [str(first), str(path)], sites_csv)
    assert counts(db)["plots"] == 4
    assert rejected(db) == {2: "associable is not a boolean"}


def test_literal_missing_file_and_empty_glob(tmp_path, db, sites_csv):
    with pytest.raises(InputError, match="nope.parquet"):
        ingest(db, [str(tmp_path / "nope.parquet")], sites_csv)
    with pytest.raises(InputError, match="no file matches"):
        ingest(db, [str(tmp_path / "*.parquet")], sites_csv)


def test_no_sites_at_all(tmp_path, db):
    with pytest.raises(InputError, match="--sites"):
        ingest(db, [str(write_parquet(tmp_path / "p.parquet", good_rows(2)))])
    assert counts(db)["plots"] == 0


# ----------------------------------------------------------------------------------------
# idempotence, file names, globs

def test_reingest_adds_nothing(tmp_path, db, sites_csv):
    path = write_parquet(tmp_path / "p.parquet", good_rows(6) + [dict(good_rows(1)[0], azimuth_deg=400.0)])
    first = ingest(db, [str(path)], sites_csv)
    assert first.files[0].status == "loaded"
    before = counts(db)
    assert before["plots"] == 6 and before["rejected_plots"] == 1 and before["ingested_files"] == 1
    again = ingest(db, [str(path)], sites_csv)
    assert again.files[0].status == "already ingested"
    assert again.files[0].file_id == first.files[0].file_id
    assert again.rows_stored == 0 and again.rows_rejected == 0
    copy = tmp_path / "renamed copy.parquet"
    shutil.copyfile(path, copy)
    third = ingest(db, [str(copy), str(path)])
    assert [f.status for f in third.files] == ["already ingested", "already ingested"]
    assert counts(db) == before


def test_same_content_twice_in_one_call_loads_once(tmp_path, db, sites_csv):
    a = write_parquet(tmp_path / "a.parquet", good_rows(4))
    b = tmp_path / "b.parquet"
    shutil.copyfile(a, b)
    summary = ingest(db, [str(a), str(b), str(a)], sites_csv)
    assert [f.status for f in summary.files] == ["loaded", "already ingested"]
    assert counts(db)["plots"] == 4


def test_hostile_file_name_is_just_a_name(tmp_path, db, sites_csv):
    name = "a'b\";c; DROP TABLE plots;--.parquet"
    path = write_parquet(tmp_path / name, good_rows(3))
    summary = ingest(db, [str(path)], sites_csv)
    assert summary.files[0].rows_stored == 3
    assert query(db, "SELECT path FROM ingested_files") == [(str(path),)]
    assert counts(db)["plots"] == 3
    csv = write_csv(tmp_path / "x'); DROP TABLE sites; --.csv",
                    ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m"],
                    ["2,Z,2024-03-01T12:00:00Z,50000,10,9000"])
    ingest(db, [str(csv)])
    assert counts(db)["plots"] == 4 and counts(db)["sites"] == 3


def test_glob_over_several_files(tmp_path, db, sites_csv):
    sub = tmp_path / "day"
    sub.mkdir()
    write_parquet(sub / "r1.parquet", good_rows(4, radar="1"))
    write_parquet(sub / "r2.parquet", good_rows(5, radar="2"))
    write_csv(sub / "r3.csv", ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m"],
              ["3,X,2024-03-01T12:00:00Z,50000,10,9000", "3,Y,2024-03-01T12:00:01Z,50000,10,-5"])
    (sub / "notes.md").write_text("not matched")
    summary = ingest(db, [str(sub / "*.parquet"), str(sub / "*.csv")], sites_csv)
    assert sorted(f.path.rsplit("/", 1)[1] for f in summary.files) == ["r1.parquet", "r2.parquet", "r3.csv"]
    assert summary.rows_stored == 11 and summary.rows_rejected == 0
    assert query(db, "SELECT radar_id, count(*) FROM plots GROUP BY 1 ORDER BY 1") == [("1", 4), ("2", 5), ("3", 2)]
    assert counts(db)["ingested_files"] == 3


# ----------------------------------------------------------------------------------------
# position forms

def _stored(db, cols):
    return {c: np.array(v) for c, v in zip(cols, zip(*query(
        db, f"SELECT {', '.join(cols)} FROM plots ORDER BY aircraft_id")))}


def _site_arrays(radar_ids):
    return tuple(np.array([SITES[r][k] for r in radar_ids]) for k in range(3))


def test_polar_only_file_gets_lat_lon(tmp_path, db, sites_csv):
    rows = good_rows(40, radar="1") + good_rows(40, radar="3", prefix="BC")
    ingest(db, [str(write_parquet(tmp_path / "p.parquet", rows))], sites_csv)
    s = _stored(db, ["radar_id", "range_m", "azimuth_deg", "altitude_m", "lat_deg", "lon_deg"])
    lat, lon, h = geodesy.polar_to_geodetic(*_site_arrays(s["radar_id"]), s["range_m"], s["azimuth_deg"],
                                            s["altitude_m"])
    assert np.max(np.abs(s["lat_deg"] - lat)) <= 1e-9
    assert np.max(np.abs(s["lon_deg"] - lon)) <= 1e-9
    # And the stored polar values are the file's.
    by_ac = {r["aircraft_id"]: r for r in rows}
    ids = [x[0] for x in query(db, "SELECT aircraft_id FROM plots ORDER BY aircraft_id")]
    assert np.array_equal(s["range_m"], [by_ac[a]["range_m"] for a in ids])
    assert np.array_equal(s["azimuth_deg"], [by_ac[a]["azimuth_deg"] for a in ids])


def test_geographic_only_file_gets_range_azimuth(tmp_path, db, sites_csv):
    rows = good_rows(60, radar="2", polar=False, geo=True)
    # One plot given on 0..360 longitudes.
    rows.append({**good_rows(1, radar="2", prefix="W", polar=False, geo=True)[0], "lon_deg": 359.0, "lat_deg": 51.2})
    ingest(db, [str(write_parquet(tmp_path / "g.parquet", rows))], sites_csv)
    s = _stored(db, ["radar_id", "range_m", "azimuth_deg", "altitude_m", "lat_deg", "lon_deg"])
    assert np.all(np.isfinite(s["range_m"])) and np.all((s["azimuth_deg"] >= 0) & (s["azimuth_deg"] < 360))
    site = _site_arrays(s["radar_id"])
    # Back to a position from the stored polar values: within 1 mm of the file's.
    x, y, z = geodesy.polar_to_ecef(*site, s["range_m"], s["azimuth_deg"], s["altitude_m"])
    tx, ty, tz = geodesy.geodetic_to_ecef(s["lat_deg"], s["lon_deg"], s["altitude_m"])
    assert np.max(np.sqrt((x - tx) ** 2 + (y - ty) ** 2 + (z - tz) ** 2)) <= 1e-3
    # The filled-in polar values are those of the generating plots.
    by_ac = {}
    for r in good_rows(60, radar="2"):
        by_ac[r["aircraft_id"]] = r
    ids = [x[0] for x in query(db, "SELECT aircraft_id FROM plots ORDER BY aircraft_id")]
    idx = [i for i, a in enumerate(ids) if a in by_ac]
    assert np.max(np.abs(s["range_m"][idx] - [by_ac[ids[i]]["range_m"] for i in idx])) <= 1e-3
    # The 0..360 longitude is stored on -180..180.
    assert query(db, "SELECT lon_deg FROM plots WHERE aircraft_id = 'W0000'")[0][0] == pytest.approx(-1.0, abs=1e-12)


def test_both_forms_given_polar_kept_and_file_lat_lon_kept(tmp_path, db, sites_csv):
    rows = good_rows(20, polar=True, geo=True)
    # Deliberately a little off from the polar form: the file's values are stored as given.
    for i, r in enumerate(rows):
        r["lat_deg"] += 1e-4 * i
        r["lon_deg"] -= 2e-4 * i
    # A row without lat/lon in a both-forms file gets them from its polar form.
    rows.append({**good_rows(1, prefix="Z")[0], "lat_deg": None, "lon_deg": None})
    ingest(db, [str(write_parquet(tmp_path / "b.parquet", rows))], sites_csv)
    got = {r[0]: r[1:] for r in query(db, "SELECT aircraft_id, range_m, azimuth_deg, lat_deg, lon_deg FROM plots")}
    for r in rows[:-1]:
        assert got[r["aircraft_id"]] == (r["range_m"], r["azimuth_deg"], r["lat_deg"], r["lon_deg"])
    z = rows[-1]
    lat, lon, _ = geodesy.polar_to_geodetic(*SITES["1"], z["range_m"], z["azimuth_deg"], z["altitude_m"])
    assert got["Z0000"][2] == pytest.approx(float(lat), abs=1e-9)
    assert got["Z0000"][3] == pytest.approx(float(lon), abs=1e-9)


# ----------------------------------------------------------------------------------------
# time stamps and identifiers

def test_timestamp_with_time_zone_is_converted_to_utc(tmp_path, db, sites_csv):
    rows = good_rows(3)
    plus2 = dt.timezone(dt.timedelta(hours=2))
    for r in rows:
        r["time"] = r["time"].replace(tzinfo=plus2)           # 12:00+02:00 = 10:00 UTC
    write = write_parquet(tmp_path / "tz.parquet", rows, {"time": pa.timestamp("us", tz="Europe/Paris")})
    assert "TIME ZONE" in str(duckdb.read_parquet(str(write)).types[2]).upper()
    ingest(db, [str(write)], sites_csv)
    got = [t for (t,) in query(db, "SELECT time FROM plots ORDER BY time")]
    assert got == [T0 - dt.timedelta(hours=2) + dt.timedelta(seconds=i) for i in range(3)]


def test_naive_timestamp_is_taken_as_utc(tmp_path, db, sites_csv):
    rows = good_rows(3)
    rows[1]["time"] = rows[1]["time"] + dt.timedelta(microseconds=250)
    ingest(db, [str(write_parquet(tmp_path / "n.parquet", rows))], sites_csv)
    assert [t for (t,) in query(db, "SELECT time FROM plots ORDER BY time")] == [r["time"] for r in rows]
    ns = write_parquet(tmp_path / "ns.parquet", good_rows(2, prefix="NS"), {"time": pa.timestamp("ns")})
    ingest(db, [str(ns)])
    assert query(db, "SELECT min(time) FROM plots WHERE aircraft_id LIKE 'NS%'") == [(T0,)]


def test_double_seconds_since_1970(tmp_path, db, sites_csv):
    rows = good_rows(3)
    epoch = dt.datetime(1970, 1, 1)
    secs = [1709294400.0, 1709294400.123456, 1709294401.5]       # 2024-03-01 12:00:00 UTC
    for r, s in zip(rows, secs):
        r["time"] = s
    ingest(db, [str(write_parquet(tmp_path / "d.parquet", rows, {"time": pa.float64()}))], sites_csv)
    got = [t for (t,) in query(db, "SELECT time FROM plots ORDER BY time")]
    assert got == [T0, T0 + dt.timedelta(microseconds=123456), T0 + dt.timedelta(seconds=1.5)]
    assert (got[0] - epoch).total_seconds() == 1709294400.0
    # Integer seconds too.
    ints = good_rows(1, prefix="INT")
    ints[0]["time"] = 1709294460
    ingest(db, [str(write_parquet(tmp_path / "i.parquet", ints, {"time": pa.int64()}))])
    assert query(db, "SELECT time FROM plots WHERE aircraft_id = 'INT0000'") == [(T0 + dt.timedelta(minutes=1),)]


def test_csv_iso_time_with_offset_and_text_ids(tmp_path, db, sites_csv):
    header = ["radar_id", "aircraft_id", "time", "range_m", "azimuth_deg", "altitude_m"]
    lines = ["1,012345,2024-03-01T14:00:00+02:00,100000,45.5,10000",
             "1,000777,2024-03-01T07:30:00.25-04:30,100000,45.5,10000",
             "2,ABC,2024-03-01 12:00:02,100000,45.5,10000",
             "2,99,1709294403.5,100000,45.5,10000"]
    ingest(db, [str(write_csv(tmp_path / "p.csv", header, lines))], sites_csv)
    got = query(db, "SELECT radar_id, aircraft_id, time FROM plots ORDER BY time")
    assert got == [("1", "012345", T0), ("1", "000777", T0 + dt.timedelta(seconds=0.25)),
                   ("2", "ABC", T0 + dt.timedelta(seconds=2)), ("2", "99", T0 + dt.timedelta(seconds=3.5))]
    types = dict(query(db, "SELECT column_name, data_type FROM information_schema.columns "
                           "WHERE table_name = 'plots'"))
    assert types["aircraft_id"] == "VARCHAR" and types["time"] == "TIMESTAMP"


def test_integer_radar_ids_match_text_site_ids(tmp_path, db, sites_csv):
    rows = good_rows(3, radar="1") + good_rows(2, radar="3", prefix="C")
    for r in rows:
        r["radar_id"] = int(r["radar_id"])
    rows.append({**good_rows(1, prefix="Q")[0], "radar_id": 7})
    path = write_parquet(tmp_path / "int.parquet", rows, {"radar_id": pa.int32()})
    summary = ingest(db, [str(path)], sites_csv)
    assert summary.files[0].reasons == {R_NO_SITE: 1}
    assert query(db, "SELECT radar_id, count(*) FROM plots GROUP BY 1 ORDER BY 1") == [("1", 3), ("3", 2)]
    # And the geometry used that radar's site.
    r, az, alt, lat = query(db, "SELECT range_m, azimuth_deg, altitude_m, lat_deg FROM plots "
                                "WHERE radar_id = '3' ORDER BY aircraft_id LIMIT 1")[0]
    assert lat == pytest.approx(float(geodesy.polar_to_geodetic(*SITES["3"], r, az, alt)[0]), abs=1e-9)


# ----------------------------------------------------------------------------------------
# the sites file

def test_sites_missing_column(tmp_path, db):
    bad = tmp_path / "sites_bad.csv"
    bad.write_text("radar_id,lat_deg,lon_deg\n1,50,4\n")
    plots = write_parquet(tmp_path / "p.parquet", good_rows(2))
    with pytest.raises(InputError, match=r"sites_bad\.csv.*'height_m'"):
        ingest(db, [str(plots)], bad)
    assert counts(db) == {"plots": 0, "rejected_plots": 0, "ingested_files": 0, "sites": 0}


@pytest.mark.parametrize("line, words", [
    ("2,95,4,100", ["row 2", "'lat_deg'", "95"]),
    ("2,50,4,abc", ["row 2", "'height_m'", "abc"]),
    ("2,50,-181,0", ["row 2", "'lon_deg'", "-181"]),
    (",50,4,0", ["row 2", "'radar_id'"]),
    ("1,50,4,0", ["row 2", "'1'", "twice"]),
])
def test_sites_bad_value_names_row_column_value(tmp_path, db, line, words):
    bad = tmp_path / "sites_bad.csv"
    bad.write_text("radar_id,lat_deg,lon_deg,height_m\n1,50,4,100\n" + line + "\n")
    plots = write_parquet(tmp_path / "p.parquet", good_rows(2))
    with pytest.raises(InputError) as err:
        ingest(db, [str(plots)], bad)
    assert "sites_bad.csv" in str(err.value)
    for w in words:
        assert w in str(err.value)
    assert counts(db)["sites"] == 0 and counts(db)["plots"] == 0


@pytest.mark.parametrize("header, line, words", [
    ("id,lat_deg,lon_deg,height_m", "1,50,4,100", ["missing required column 'radar_id'"]),
    ("radar_id,lat_deg,lon_deg,height_m,sac,sic", "1,50,4,100,abc,3", ["row 1", "'sac'", "abc"]),
    ("radar_id,lat_deg,lon_deg,height_m,sac,sic", "1,50,4,100,7,1.5", ["row 1", "'sic'", "1.5"]),
    ("radar_id,lat_deg,lon_deg,height_m,sac,sic", "1,50,4,100,256,1", ["row 1", "'sac'", "256"]),
])
def test_sites_bad_columns(tmp_path, db, header, line, words):
    bad = tmp_path / "sites_bad.csv"
    bad.write_text(header + "\n" + line + "\n")
    with pytest.raises(InputError) as err:
        ingest(db, [str(write_parquet(tmp_path / "p.parquet", good_rows(2)))], bad)
    for w in ["sites_bad.csv"] + words:
        assert w in str(err.value)


def test_sites_csv_ids_stay_text(tmp_path, db):
    sites = tmp_path / "sites.csv"
    sites.write_text("radar_id,lat_deg,lon_deg,height_m,name,sac,sic\n007,50,4,100,Alpha,25,1\n1,51,5,0,,25,2\n")
    rows = good_rows(2, radar="1")
    rows[0]["radar_id"] = "007"
    summary = ingest(db, [str(write_parquet(tmp_path / "p.parquet", rows))], sites)
    assert summary.rows_stored == 2
    assert query(db, "SELECT radar_id, name, sac, sic FROM sites ORDER BY 1") == [
        ("007", "Alpha", 25, 1), ("1", None, 25, 2)]


def test_sites_parquet_with_integer_ids(tmp_path, db):
    sites = tmp_path / "sites.parquet"
    pq.write_table(pa.table({"radar_id": pa.array([1, 2], pa.int64()), "lat_deg": [50.0, 51.0],
                             "lon_deg": [4.0, 5.5], "height_m": [100.0, 50.0], "sac": [0, 0], "sic": [1, 2]}), sites)
    summary = ingest(db, [str(write_parquet(tmp_path / "p.parquet", good_rows(3)))], sites)
    assert summary.sites_loaded == 2 and summary.rows_stored == 3
    assert query(db, "SELECT radar_id, sac, sic FROM sites ORDER BY 1") == [("1", 0, 1), ("2", 0, 2)]


def test_changed_site_refused_unless_update(tmp_path, db, sites_csv):
    ingest(db, [str(write_parquet(tmp_path / "p.parquet", good_rows(3)))], sites_csv)
    before = counts(db)
    moved = tmp_path / "moved.csv"
    moved.write_text("radar_id,lat_deg,lon_deg,height_m\n1,50.001,4.0,100.0\n2,51.0,5.5,50.0\n")
    later = write_parquet(tmp_path / "q.parquet", good_rows(3, prefix="L"))
    with pytest.raises(InputError, match=r"moved\.csv.*radar '1'.*update-sites"):
        ingest(db, [str(later)], moved)
    assert counts(db) == before
    assert query(db, "SELECT lat_deg FROM sites WHERE radar_id = '1'") == [(50.0,)]
    # The same sites again (within rounding) is no change.
    ingest(db, [str(later)], sites_csv)
    assert counts(db)["plots"] == 6
    summary = ingest(db, [str(later)], moved, update_sites=True)
    assert summary.sites_loaded == 2
    assert query(db, "SELECT lat_deg FROM sites WHERE radar_id = '1'") == [(50.001,)]
    assert counts(db)["sites"] == 3


# ----------------------------------------------------------------------------------------
# the command line

def test_cli_missing_column_exits_2_naming_file_and_column(tmp_path, db, sites_csv):
    bad, _ = _bad_missing_column(tmp_path)
    result = CliRunner().invoke(app, ["ingest", str(bad), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 2, result.output
    assert "Error:" in result.stderr
    assert "no_alt.parquet" in result.stderr and "altitude_m" in result.stderr
    assert "Traceback" not in result.output
    assert counts(db)["plots"] == 0


def test_cli_bad_rows_exit_0_with_reason_summary(tmp_path, db, sites_csv):
    rows = good_rows(7) + [dict(good_rows(1, prefix="X")[0], azimuth_deg=360.0),
                           dict(good_rows(1, prefix="Y")[0], range_m=-1.0),
                           dict(good_rows(1, prefix="W")[0], range_m=-2.0)]
    path = write_parquet(tmp_path / "rows.parquet", rows)
    runner = CliRunner()
    result = runner.invoke(app, ["ingest", str(path), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert f"{path}: 7 plots stored, 3 rejected" in out
    lines = {line.split(None, 2)[2]: int(line.split()[1]) for line in out.splitlines()
             if line.strip().startswith("rejected ")}
    assert lines == {R_AZ_RANGE: 1, R_RANGE_LE0: 2}
    assert "total: 7 plots stored, 3 rejected, 1 files" in out
    again = runner.invoke(app, ["ingest", str(path), "--db", str(db)])
    assert again.exit_code == 0 and "already ingested" in again.stdout
    assert counts(db)["plots"] == 7


@pytest.mark.parametrize("form", ["both", "polar", "geo", "both-with-duplicate"])
def test_plots_are_stored_in_file_order(tmp_path, db, sites_csv, form):
    """Many row groups (a parallel scan), time stamps not in file order: the table keeps file order."""
    n = 60000
    rng = np.random.default_rng(11)
    secs = rng.permutation(n).astype(float)
    radar = np.array(["1", "2", "3"])[rng.integers(0, 3, n)]
    r, az, alt = rng.uniform(15e3, 400e3, n), rng.uniform(0, 360, n), rng.uniform(1000, 12000, n)
    cols = {"radar_id": pa.array(radar), "aircraft_id": pa.array([f"K{i}" for i in range(n)]),
            "time": pa.array(1709294400.0 + secs), "altitude_m": pa.array(alt)}
    if form != "geo":
        cols.update(range_m=pa.array(r), azimuth_deg=pa.array(az))
    if form != "polar":
        site = tuple(np.array([SITES[x][k] for x in radar]) for k in range(3))
        lat, lon, _ = geodesy.polar_to_geodetic(*site, r, az, alt)
        cols.update(lat_deg=pa.array(lat), lon_deg=pa.array(lon))
    table = pa.table(cols)
    expected = [f"K{i}" for i in range(n)]
    if form == "both-with-duplicate":
        table = pa.concat_tables([table, table.slice(123, 1)])
    pq.write_table(table, tmp_path / "order.parquet", row_group_size=5000)
    summary = ingest(db, [str(tmp_path / "order.parquet")], sites_csv)
    assert summary.rows_stored == n
    assert summary.rows_rejected == (1 if form == "both-with-duplicate" else 0)
    assert [a for (a,) in query(db, "SELECT aircraft_id FROM plots")] == expected
