"""Ingest refuses what no sensor produces, and a call is all or nothing (issue 12, section 2).

Every test writes the real bad file and ingests it through the library or the CLI.
"""
from __future__ import annotations

import datetime as dt
import unicodedata

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pipeline import geodesy
from pipeline.cli import app
from pipeline.errors import InputError
from pipeline.store import db as store
from pipeline.store.ingest import IngestBounds, ingest
from conftest import query

T0 = dt.datetime(2024, 3, 1, 12, 0, 0)
SITE = (50.0, 4.0, 100.0)


@pytest.fixture
def sites_csv(tmp_path):
    path = tmp_path / "sites.csv"
    path.write_text("radar_id,lat_deg,lon_deg,height_m\n1,50.0,4.0,100.0\n2,51.0,5.5,50.0\n")
    return path


@pytest.fixture
def db(tmp_path):
    return tmp_path / "store.duckdb"


def plots_table(n, radar="1", prefix="AC", start=T0, **overrides):
    cols = {
        "radar_id": pa.array([radar] * n),
        "aircraft_id": pa.array([f"{prefix}{i:04d}" for i in range(n)]),
        "time": pa.array([start + dt.timedelta(seconds=i) for i in range(n)], pa.timestamp("us")),
        "range_m": pa.array([40e3 + 500.0 * i for i in range(n)]),
        "azimuth_deg": pa.array([(7.0 * i) % 360.0 for i in range(n)]),
        "altitude_m": pa.array([9000.0] * n),
    }
    for k, v in overrides.items():
        if v is None:
            cols.pop(k)
        else:
            cols[k] = v
    return pa.table(cols)


def state(db):
    """Everything an ingest may write, to compare before and after."""
    return {t: query(db, f"SELECT * FROM {t} ORDER BY ALL")
            for t in ("plots", "rejected_plots", "ingested_files", "sites")}


def reasons(db):
    return dict(query(db, "SELECT row_number, reason FROM rejected_plots ORDER BY row_number"))


def damage_a_data_page(path, column):
    """Overwrite the header of the column's first data page with garbage bytes."""
    meta = pq.ParquetFile(path).metadata.row_group(0)
    col = next(meta.column(i) for i in range(meta.num_columns) if meta.column(i).path_in_schema == column)
    data = bytearray(path.read_bytes())
    data[col.data_page_offset:col.data_page_offset + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))


# ------------------------------------------------------------------ all or nothing

def test_damaged_parquet_page_beside_a_good_file_writes_nothing(tmp_path, db, sites_csv):
    first = tmp_path / "first.parquet"
    pq.write_table(plots_table(50, prefix="OLD"), first)
    ingest(db, [str(first)], sites_csv)
    before = state(db)

    good = tmp_path / "good.parquet"
    pq.write_table(plots_table(2000, prefix="NEW"), good)
    bad = tmp_path / "bad.parquet"
    pq.write_table(plots_table(2000, prefix="BAD"), bad, compression="none")
    damage_a_data_page(bad, "range_m")

    result = CliRunner().invoke(app, ["ingest", str(good), str(bad), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in result.output
    assert "bad.parquet" in lines[0] and "column 'range_m'" in lines[0] and "nothing was written" in lines[0]
    # The good file given first is not committed either; the store opens and is as it was.
    assert state(db) == before
    store.connect(db).close()


def test_broken_csv_line_beside_a_good_file_writes_nothing(tmp_path, db, sites_csv):
    good = tmp_path / "good.parquet"
    pq.write_table(plots_table(10), good)
    bad = tmp_path / "bad.csv"
    bad.write_text("radar_id,aircraft_id,time,range_m,azimuth_deg,altitude_m\n"
                   "1,A,2024-03-01T12:00:00Z,1000,1,100\n"
                   # Beyond what DuckDB's sniffer samples: the broken line is met while loading.
                   + "".join(f"1,B{i},2024-03-01T12:00:{i % 60:02d}Z,1000,1,100\n" for i in range(30000))
                   + "1,C,2024-03-01T12:00:05Z,1000,1,100,surplus\n")
    with pytest.raises(InputError, match="bad.csv") as err:
        ingest(db, [str(good), str(bad)], sites_csv)
    assert "\n" not in str(err.value)
    assert "Line: 30003" in str(err.value) and "Expected Number of Columns: 6 Found: 7" in str(err.value)
    assert query(db, "SELECT count(*) FROM plots") == [(0,)]
    assert query(db, "SELECT count(*) FROM ingested_files") == [(0,)]
    assert query(db, "SELECT count(*) FROM sites") == [(0,)]   # the sites of the call are not kept either


# ------------------------------------------------------------------ bounds

def test_values_no_sensor_produces_are_rejected_with_their_reason(tmp_path, db, sites_csv):
    now = dt.datetime.now(dt.timezone.utc).replace(tzinfo=None)
    times = [T0] * 9 + [dt.datetime(1, 1, 1), dt.datetime(9999, 12, 31), now + dt.timedelta(days=2),
                        dt.datetime(1989, 12, 31, 23, 59), now + dt.timedelta(hours=20)]
    n = len(times)
    ranges = [40e3, 1e15, 2_000_001.0, 2_000_000.0] + [40e3] * (n - 4)
    alts = [9000.0] * 4 + [30_001.0, -1_001.0, 30_000.0, -999.0, float("inf")] + [9000.0] * 5
    table = plots_table(n, time=pa.array(times, pa.timestamp("us")), range_m=pa.array(ranges),
                        altitude_m=pa.array(alts))
    path = tmp_path / "absurd.parquet"
    pq.write_table(table, path)
    summary = ingest(db, [str(path)], sites_csv)
    r_range = "range_m above 2000000 m (bound max_range_m)"
    r_alt = "altitude_m outside [-1000, 30000] m (bounds min_altitude_m, max_altitude_m)"
    got = reasons(db)
    assert {k: v for k, v in got.items() if not v.startswith("time more")} == {
        2: r_range, 3: r_range, 5: r_alt, 6: r_alt, 9: r_alt,
        10: "time before 1990-01-01 00:00:00 (bound min_time)", 13: "time before 1990-01-01 00:00:00 (bound min_time)"}
    assert got[11].startswith("time more than 86400 s after the ingest's clock") and got[12] == got[11]
    # At the bound, and 20 h ahead (clocks do run ahead), rows are stored.
    assert summary.files[0].rows_stored == 5 and summary.rows_rejected == 9


def test_geographic_plot_far_from_its_radar_is_rejected(tmp_path, db, sites_csv):
    table = plots_table(2, range_m=None, azimuth_deg=None,
                        lat_deg=pa.array([50.5, -50.0]), lon_deg=pa.array([4.5, -176.0]))
    path = tmp_path / "geo.parquet"
    pq.write_table(table, path)
    ingest(db, [str(path)], sites_csv)
    assert reasons(db) == {2: "lat_deg/lon_deg farther than 2000000 m from the radar (bound max_range_m)"}


def test_pressure_altitude_bounds(tmp_path, db, sites_csv):
    table = plots_table(4, altitude_m=None, pressure_altitude_ft=pa.array([35000.0, 100000.0, -4000.0, -1000.0]))
    path = tmp_path / "p.parquet"
    pq.write_table(table, path)
    ingest(db, [str(path)], sites_csv)
    r = ("pressure_altitude_ft outside [-3300, 98500] ft (bounds min_pressure_altitude_ft, "
         "max_pressure_altitude_ft)")
    assert reasons(db) == {2: r, 3: r}


def test_bounds_are_settings(tmp_path, db, sites_csv):
    path = tmp_path / "p.parquet"
    pq.write_table(plots_table(3, range_m=pa.array([20e3, 300e3, 600e3])), path)
    ingest(db, [str(path)], sites_csv, bounds=IngestBounds(max_range_m=500e3))
    assert reasons(db) == {3: "range_m above 500000 m (bound max_range_m)"}
    with pytest.raises(InputError, match="max_range_m"):
        ingest(db, [str(path)], sites_csv, bounds=IngestBounds(max_range_m=float("nan")))


# ------------------------------------------------------------------ identifiers

def test_unicode_ids_typed_two_ways_are_one(tmp_path, db):
    composed, decomposed = "R\u00e9", "Re\u0301"
    assert composed != decomposed and unicodedata.normalize("NFC", decomposed) == composed
    sites = tmp_path / "sites.csv"
    sites.write_text(f"radar_id,lat_deg,lon_deg,height_m\n {decomposed}\t,50.0,4.0,100.0\n", encoding="utf-8")
    table = plots_table(4, radar=composed)
    ids = pa.array([composed, decomposed, f"  {decomposed}", f"{composed}\u00a0"])
    table = table.set_column(0, "radar_id", ids)
    table = table.set_column(1, "aircraft_id", pa.array(["Zo\u0308e ", "Z\u00f6e", "X1", " "]))
    path = tmp_path / "ids.parquet"
    pq.write_table(table, path)
    ingest(db, [str(path)], sites)
    assert query(db, "SELECT radar_id FROM sites") == [(composed,)]
    assert query(db, "SELECT DISTINCT radar_id FROM plots") == [(composed,)]
    assert query(db, "SELECT aircraft_id FROM plots ORDER BY time") == [("Z\u00f6e",), ("Z\u00f6e",), ("X1",)]
    assert reasons(db) == {4: "aircraft_id is null or empty"}
    # The same site typed the other way is the same site: no "differs" refusal.
    sites.write_text(f"radar_id,lat_deg,lon_deg,height_m\n{composed},50.0,4.0,100.0\n", encoding="utf-8")
    ingest(db, [str(path)], sites)


# ------------------------------------------------------------------ empty files

@pytest.mark.parametrize("kind", ["zero-byte csv", "header-only csv", "zero-row parquet", "zero-byte parquet"])
def test_empty_file_loads_nothing_and_says_so(tmp_path, db, sites_csv, kind):
    if kind == "zero-byte csv":
        path = tmp_path / "e.csv"
        path.write_bytes(b"")
    elif kind == "header-only csv":
        path = tmp_path / "e.csv"
        path.write_text("radar_id,aircraft_id,time,range_m,azimuth_deg,altitude_m\n")
    elif kind == "zero-row parquet":
        path = tmp_path / "e.parquet"
        pq.write_table(plots_table(0), path)
    else:
        path = tmp_path / "e.parquet"
        path.write_bytes(b"")
    good = tmp_path / "good.parquet"
    pq.write_table(plots_table(5), good)
    result = CliRunner().invoke(app, ["ingest", str(path), str(good), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 0, result.output
    assert f"Warning: {path}: the file has no rows; nothing loaded" in result.output
    assert query(db, "SELECT count(*) FROM plots") == [(5,)]
    assert query(db, "SELECT path FROM ingested_files") == [(str(good),)]


# ------------------------------------------------------------------ --update-sites

def test_update_sites_places_stored_plots_again_from_their_input_form(tmp_path, db, sites_csv):
    n = 6
    polar = plots_table(n, prefix="POL")
    lat, lon, _ = geodesy.polar_to_geodetic(*SITE, np.linspace(30e3, 90e3, n), np.linspace(10, 300, n),
                                            np.full(n, 9000.0))
    geo = plots_table(n, prefix="GEO", range_m=None, azimuth_deg=None,
                      lat_deg=pa.array(lat), lon_deg=pa.array(lon))
    pq.write_table(polar, tmp_path / "polar.parquet")
    pq.write_table(geo, tmp_path / "geo.parquet")
    ingest(db, [str(tmp_path / "polar.parquet"), str(tmp_path / "geo.parquet")], sites_csv)
    assert query(db, "SELECT input_form, count(*) FROM plots GROUP BY 1 ORDER BY 1") == [
        ("geographic", n), ("polar", n)]

    moved = tmp_path / "moved.csv"
    new_site = (50.2, 4.3, 250.0)
    moved.write_text(f"radar_id,lat_deg,lon_deg,height_m\n1,{new_site[0]},{new_site[1]},{new_site[2]}\n")
    with pytest.raises(InputError, match="--update-sites"):
        ingest(db, [], moved)
    ingest(db, [], moved, update_sites=True)

    pol = np.array(query(db, "SELECT range_m, azimuth_deg, lat_deg, lon_deg FROM plots "
                             "WHERE aircraft_id LIKE 'POL%' ORDER BY aircraft_id"))
    np.testing.assert_allclose(pol[:, 0], polar["range_m"].to_numpy())          # as measured
    la, lo, _ = geodesy.polar_to_geodetic(*new_site, pol[:, 0], pol[:, 1], np.full(n, 9000.0))
    np.testing.assert_allclose(pol[:, 2], la, atol=1e-9)                          # placed at the new site
    np.testing.assert_allclose(pol[:, 3], lo, atol=1e-9)

    g = np.array(query(db, "SELECT range_m, azimuth_deg, lat_deg, lon_deg FROM plots "
                           "WHERE aircraft_id LIKE 'GEO%' ORDER BY aircraft_id"))
    np.testing.assert_allclose(g[:, 2], lat, atol=1e-12)                          # as given
    r, a, _ = geodesy.geodetic_to_polar(*new_site, lat, lon, np.full(n, 9000.0))
    np.testing.assert_allclose(g[:, 0], r, atol=1e-6)                              # seen from the new site
    np.testing.assert_allclose(g[:, 1], a, atol=1e-9)


def test_update_sites_that_cannot_place_a_plot_changes_nothing(tmp_path, db, sites_csv):
    pq.write_table(plots_table(3, range_m=pa.array([9200.0, 30e3, 40e3])), tmp_path / "p.parquet")
    ingest(db, [str(tmp_path / "p.parquet")], sites_csv)
    before = state(db)
    moved = tmp_path / "moved.csv"
    moved.write_text("radar_id,lat_deg,lon_deg,height_m\n1,50.0,4.0,-400.0\n")   # 9.4 km below the plot
    with pytest.raises(InputError, match="radar '1': 1 stored plots cannot be placed"):
        ingest(db, [], moved, update_sites=True)
    assert state(db) == before


@pytest.mark.parametrize("column, values, words", [
    ("range_m", pa.array([[1.0], [2.0]]), "column 'range_m' has type DOUBLE[]: expected a number"),
    ("radar_id", pa.array([b"1", b"2"], pa.binary()), "column 'radar_id' has type BLOB: expected text"),
])
def test_column_of_a_type_no_value_can_be_read_from_is_refused(tmp_path, db, sites_csv, column, values, words):
    path = tmp_path / "types.parquet"
    pq.write_table(plots_table(2, **{column: values}), path)
    result = CliRunner().invoke(app, ["ingest", str(path), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 2
    assert "types.parquet" in result.output and words in result.output
