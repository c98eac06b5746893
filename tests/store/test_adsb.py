"""ADS-B reports in: `ingest --adsb` Parquet/CSV files and CAT021 records of recordings."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from adsb_fixtures import quantise_adsb, simulate_reports, write_cat021
from asterix_fixtures import write_cat048
from conftest import cli, query
from pipeline.errors import InputError
from pipeline.store import adsb, ingest

T0 = dt.datetime(2026, 1, 15, 8, 0, tzinfo=dt.timezone.utc)


def reports(n=50, seed=1):
    return simulate_reports(n, seed=seed, start_s=T0.timestamp())


def test_parquet_round_trip_and_idempotence(tmp_path):
    r = reports()
    pq.write_table(r, tmp_path / "a.parquet")
    db = tmp_path / "s.duckdb"
    s = adsb.ingest_adsb(db, [str(tmp_path / "a.parquet")])
    assert (s.rows_stored, s.rows_rejected) == (50, 0)
    rows = query(db, "SELECT aircraft_id, epoch_us(time), lat_deg, lon_deg, geometric_altitude_m, "
                     "pressure_altitude_ft, nacp, nic, nucp FROM adsb_reports ORDER BY time")
    order = np.argsort(r.column("time").cast(pa.int64()).to_numpy())
    for row, i in zip(rows, order):
        assert row[0] == r.column("aircraft_id")[int(i)].as_py()
        assert row[1] == r.column("time").cast(pa.int64())[int(i)].as_py()
        assert row[2] == pytest.approx(r.column("lat_deg")[int(i)].as_py(), abs=1e-12)
        assert row[4] == pytest.approx(r.column("geometric_altitude_m")[int(i)].as_py(), abs=1e-9)
        assert row[6] == r.column("nacp")[int(i)].as_py() and row[8] is None
    again = adsb.ingest_adsb(db, [str(tmp_path / "a.parquet")])
    assert again.files[0].status == "already ingested"
    assert query(db, "SELECT count(*), min(format) FROM adsb_reports JOIN ingested_files USING (file_id)") \
        == [(50, "adsb-parquet")]


def test_csv_validation_reasons(tmp_path):
    text = "\n".join([
        "aircraft_id,time,lat_deg,lon_deg,geometric_altitude_m,pressure_altitude_ft,nacp,nic,extra",
        "4ca1f2,2026-01-15T08:00:00Z,52.0,4.0,10000,33000,9,8,x",        # good (lower case -> upper)
        "4CA1F2,2026-01-15T08:00:00Z,52.1,4.1,10010,33000,9,8,x",        # duplicate of row 1
        "4CA1F2,2026-01-15T08:00:01Z,52.1,359.5,,33000,9,,x",            # good: pressure only, lon wrapped
        "XYZ123,2026-01-15T08:00:02Z,52.0,4.0,10000,,9,8,x",
        "4CA1F,2026-01-15T08:00:02Z,52.0,4.0,10000,,9,8,x",
        "4CA1F3,yesterday,52.0,4.0,10000,,9,8,x",
        "4CA1F3,2026-01-15T08:00:03Z,95.0,4.0,10000,,9,8,x",
        "4CA1F3,2026-01-15T08:00:04Z,NaN,4.0,10000,,9,8,x",
        "4CA1F3,2026-01-15T08:00:05Z,52.0,4.0,,,9,8,x",
        "4CA1F3,2026-01-15T08:00:06Z,52.0,4.0,10000,,12,8,x",
        "4CA1F3,2026-01-15T08:00:07Z,52.0,4.0,ten,,9,8,x",
        ",2026-01-15T08:00:08Z,52.0,4.0,10000,,9,8,x",
    ])
    (tmp_path / "a.csv").write_text(text + "\n")
    db = tmp_path / "s.duckdb"
    s = adsb.ingest_adsb(db, [str(tmp_path / "a.csv")])
    f = s.files[0]
    assert (f.rows_read, f.rows_stored) == (12, 2)
    assert query(db, "SELECT aircraft_id, lon_deg, geometric_altitude_m, pressure_altitude_ft, nic "
                     "FROM adsb_reports ORDER BY time") == [
        ("4CA1F2", 4.0, 10000.0, 33000.0, 8), ("4CA1F2", -0.5, None, 33000.0, None)]
    got = dict(query(db, "SELECT row_number, reason FROM rejected_adsb_reports ORDER BY 1"))
    assert got == {
        2: "duplicate report (same aircraft_id and time in the file)",
        4: "aircraft_id is not an ICAO address (6 hex digits)",
        5: "aircraft_id is not an ICAO address (6 hex digits)",
        6: "time is null or not a time",
        7: "lat_deg outside [-90, 90]",
        8: "lat_deg is null or NaN",
        9: "no height: geometric_altitude_m and pressure_altitude_ft are null or NaN",
        10: "nacp is not an integer in 0..11",
        11: "geometric_altitude_m is not a number",
        12: "aircraft_id is null",
    }
    assert sum(f.reasons.values()) == 10


def test_duplicate_of_a_stored_report(tmp_path):
    r = reports(20)
    pq.write_table(r, tmp_path / "a.parquet")
    pq.write_table(r.slice(0, 5).set_column(2, "lat_deg", pa.array([1.0] * 5)), tmp_path / "b.parquet")
    db = tmp_path / "s.duckdb"
    s = adsb.ingest_adsb(db, [str(tmp_path / "a.parquet"), str(tmp_path / "b.parquet")])
    assert [(f.rows_stored, f.rows_rejected) for f in s.files] == [(20, 0), (0, 5)]
    assert s.files[1].reasons == {"duplicate report (same aircraft_id and time already stored)": 5}


def test_a_bad_file_writes_nothing(tmp_path):
    pq.write_table(reports(10), tmp_path / "good.parquet")
    pq.write_table(reports(10).drop(["geometric_altitude_m"]), tmp_path / "bad.parquet")
    db = tmp_path / "s.duckdb"
    with pytest.raises(InputError, match=r"bad\.parquet: missing required ADS-B column 'geometric_altitude_m'"):
        adsb.ingest_adsb(db, [str(tmp_path / "good.parquet"), str(tmp_path / "bad.parquet")])
    assert query(db, "SELECT count(*) FROM adsb_reports") == [(0,)]
    assert query(db, "SELECT count(*) FROM ingested_files") == [(0,)]


def test_cli_ingest_adsb(tmp_path):
    pacsv.write_csv(reports(30), tmp_path / "a.csv")
    db = tmp_path / "s.duckdb"
    r = cli("ingest", "--db", db, "--adsb", tmp_path / "a.csv")
    assert r.returncode == 0, r.stderr
    assert "30 ADS-B reports stored, 0 rejected" in r.stdout
    pq.write_table(reports(3).drop(["lat_deg"]), tmp_path / "b.parquet")
    r = cli("ingest", "--db", db, "--adsb", tmp_path / "b.parquet")
    assert r.returncode == 2 and "b.parquet: missing required ADS-B column 'lat_deg'" in r.stderr


def test_cat021_in_a_recording_goes_to_adsb_reports(tmp_path):
    """One pcap with CAT048 plots and CAT021 reports: plots to `plots`, ADS-B to `adsb_reports`,
    in one file and transaction; values as encoded (libasterix) to their LSB."""
    from asterix_fixtures import encode_blocks, frame_blocks
    from adsb_fixtures import encode_cat021_blocks
    r = reports(120)
    sites = pa.table({"radar_id": ["R1"], "lat_deg": [52.0], "lon_deg": [4.0], "height_m": [10.0],
                      "sac": [30], "sic": [1]})
    t = np.sort(T0.timestamp() + np.linspace(0, 300, 40))
    plots = pa.table({"radar_id": ["R1"] * 40, "aircraft_id": ["4CA1F2"] * 40,
                      "time": pa.array((t * 1e6).astype(np.int64), pa.timestamp("us", tz="UTC")),
                      "range_m": np.linspace(50e3, 80e3, 40), "azimuth_deg": np.linspace(10, 20, 40),
                      "altitude_m": [9000.0] * 40})
    blocks = sorted(encode_blocks(plots, sites) + encode_cat021_blocks(r), key=lambda b: b[1])
    (tmp_path / "mix.pcap").write_bytes(frame_blocks(blocks, "pcap"))
    pacsv.write_csv(sites, tmp_path / "sites.csv")
    db = tmp_path / "s.duckdb"
    s = ingest.ingest(db, [str(tmp_path / "mix.pcap")], tmp_path / "sites.csv")
    f = s.files[0]
    assert (f.rows_stored, f.adsb_stored, f.adsb_reasons) == (40, 120, {})
    assert query(db, "SELECT min(file_id), max(file_id), count(*) FROM adsb_reports") == [(f.file_id, f.file_id, 120)]
    q = quantise_adsb(r)
    got = query(db, "SELECT aircraft_id, epoch_us(time), lat_deg, lon_deg, geometric_altitude_m, "
                    "pressure_altitude_ft, nacp, nic, sac, sic, time_source FROM adsb_reports ORDER BY time, aircraft_id")
    order = np.lexsort((np.array(r.column("aircraft_id").to_pylist()), q["t_us"]))
    for row, i in zip(got, order):
        assert row[0] == r.column("aircraft_id")[int(i)].as_py()
        assert abs(row[1] - q["t_us"][i]) <= 7812.5 / 2 + 1   # 1/128 s ticks
        assert row[2] == pytest.approx(q["lat"][i] * q["deg_lsb"], abs=1e-12)
        assert row[3] == pytest.approx(q["lon"][i] * q["deg_lsb"], abs=1e-12)
        assert row[4] == pytest.approx(q["hgt"][i] * 6.25 * 0.3048, abs=1e-9)
        assert row[5] == q["fl4"][i] * 25
        assert (row[6], row[7]) == (r.column("nacp")[int(i)].as_py(), r.column("nic")[int(i)].as_py())
        assert row[8:] == (40, 1, "071")
    # the same recording again adds nothing
    again = ingest.ingest(db, [str(tmp_path / "mix.pcap")])
    assert again.files[0].status == "already ingested"
    assert query(db, "SELECT count(*) FROM adsb_reports") == [(120,)]


def test_recording_of_cat021_only_is_recorded_for_its_reports(tmp_path):
    from asterix_fixtures import frame_blocks
    from adsb_fixtures import encode_cat021_blocks
    r = reports(30)
    sites = pa.table({"radar_id": ["R1"], "lat_deg": [52.0], "lon_deg": [4.0], "height_m": [10.0],
                      "sac": [30], "sic": [1]})
    (tmp_path / "adsb.pcap").write_bytes(frame_blocks(sorted(encode_cat021_blocks(r), key=lambda b: b[1]), "pcap"))
    pacsv.write_csv(sites, tmp_path / "sites.csv")
    db = tmp_path / "s.duckdb"
    f = ingest.ingest(db, [str(tmp_path / "adsb.pcap")], tmp_path / "sites.csv").files[0]
    assert (f.status, f.rows_stored, f.adsb_stored) == ("loaded", 0, 30)
    assert query(db, "SELECT count(*), min(file_id) FROM adsb_reports") == [(30, f.file_id)]
    assert ingest.ingest(db, [str(tmp_path / "adsb.pcap")]).files[0].status == "already ingested"
    assert query(db, "SELECT count(*) FROM adsb_reports") == [(30,)]


def test_adsb_call_is_all_or_nothing_and_empty_files_say_so(tmp_path):
    pq.write_table(reports(10), tmp_path / "good.parquet")
    (tmp_path / "empty.csv").write_bytes(b"")
    db = tmp_path / "s.duckdb"
    s = adsb.ingest_adsb(db, [str(tmp_path / "good.parquet"), str(tmp_path / "empty.csv")])
    assert [f.status for f in s.files] == ["loaded", "empty"]
    # a second file that fails while loading rolls back the first one of the same call
    pq.write_table(reports(10, seed=2), tmp_path / "a.parquet")
    (tmp_path / "b.csv").write_text(
        "aircraft_id,time,lat_deg,lon_deg,geometric_altitude_m\n"
        # beyond what DuckDB's sniffer samples: the broken line is met while loading
        + "".join(f"{i:06X},2026-01-15T08:00:00Z,52.0,4.0,10000\n" for i in range(30000))
        + "4CA1F2,2026-01-15T08:00:01Z,52.0,4.0,10000,surplus\n")
    with pytest.raises(InputError, match=r"b\.csv: cannot read as csv") as err:
        adsb.ingest_adsb(db, [str(tmp_path / "a.parquet"), str(tmp_path / "b.csv")])
    assert "Expected Number of Columns: 5 Found: 6" in str(err.value)
    assert query(db, "SELECT count(*) FROM adsb_reports") == [(10,)]
    assert query(db, "SELECT count(*) FROM ingested_files") == [(1,)]
