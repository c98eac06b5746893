"""Pressure altitude as an input (issue 10, item 1), and the schema-2 migration."""
from __future__ import annotations

import datetime as dt

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pipeline import geodesy
from pipeline import run as run_mod
from pipeline import sim
from pipeline.cli import app
from pipeline.settings import RunSettings
from pipeline.store import db as store
from pipeline.store import sqlfiles
from pipeline.store.ingest import ingest
from conftest import query
from test_ingest_hardening import db, sites_csv  # noqa: F401  (fixtures)

T0 = dt.datetime(2024, 3, 1, 12, 0, 0)
SITE = (50.0, 4.0, 100.0)
FT_M = 0.3048


def table(n, **cols):
    base = {
        "radar_id": pa.array(["1"] * n), "aircraft_id": pa.array([f"A{i}" for i in range(n)]),
        "time": pa.array([T0 + dt.timedelta(seconds=i) for i in range(n)], pa.timestamp("us")),
        "range_m": pa.array([60e3 + 1e3 * i for i in range(n)]),
        "azimuth_deg": pa.array([10.0 * i for i in range(n)]),
    }
    base.update(cols)
    return pa.table({k: v for k, v in base.items() if v is not None})


def test_pressure_only_file_stores_what_was_measured(tmp_path, db, sites_csv):
    fl = np.array([350.0, 120.0, 50.0])
    path = tmp_path / "modec.parquet"
    pq.write_table(table(3, pressure_altitude_ft=pa.array(fl * 100.0)), path)
    ingest(db, [str(path)], sites_csv)
    rows = query(db, "SELECT altitude_m, pressure_altitude_ft, height_source, input_form, range_m, "
                     "azimuth_deg, lat_deg, lon_deg FROM plots ORDER BY time")
    assert [r[:4] for r in rows] == [(None, f * 100.0, "pressure (ISA)", "polar") for f in fl]
    # The geographic form is filled, provisionally at the ISA height of the pressure altitude.
    r = np.array([row[4:] for row in rows])
    lat, lon, _ = geodesy.polar_to_geodetic(*SITE, r[:, 0], r[:, 1], fl * 100.0 * FT_M)
    np.testing.assert_allclose(r[:, 2], lat, atol=1e-12)
    np.testing.assert_allclose(r[:, 3], lon, atol=1e-12)


def test_both_heights_given_geometric_places_and_both_are_kept(tmp_path, db, sites_csv):
    path = tmp_path / "both.parquet"
    pq.write_table(table(3, altitude_m=pa.array([10_500.0, float("nan"), None]),
                         pressure_altitude_ft=pa.array([35_000.0, 20_000.0, float("nan")])), path)
    ingest(db, [str(path)], sites_csv)
    assert query(db, "SELECT altitude_m, pressure_altitude_ft, height_source FROM plots ORDER BY time") == [
        (10_500.0, 35_000.0, "geometric"), (None, 20_000.0, "pressure (ISA)")]
    assert query(db, "SELECT row_number, reason FROM rejected_plots") == [
        (3, "no height: altitude_m and pressure_altitude_ft are null or NaN")]


def test_geographic_pressure_only_file_gets_its_polar_form_at_the_isa_height(tmp_path, db, sites_csv):
    lat, lon, _ = geodesy.polar_to_geodetic(*SITE, np.array([80e3]), np.array([45.0]), np.array([9000.0]))
    lat, lon = float(lat[0]), float(lon[0])
    path = tmp_path / "geo.csv"
    path.write_text("radar_id,aircraft_id,time,lat_deg,lon_deg,pressure_altitude_ft\n"
                    f"1,A,2024-03-01T12:00:00Z,{lat!r},{lon!r},{9000.0 / FT_M!r}\n"
                    f"1,B,2024-03-01T12:00:00Z,{lat!r},{lon!r},FL350\n")
    ingest(db, [str(path)], sites_csv)
    (rng, az, src, form), = query(db, "SELECT range_m, azimuth_deg, height_source, input_form FROM plots")
    assert (src, form) == ("pressure (ISA)", "geographic")
    assert abs(rng - 80e3) < 1e-6 and abs(az - 45.0) < 1e-9
    assert query(db, "SELECT reason FROM rejected_plots") == [("pressure_altitude_ft is not a number",)]


def test_file_with_neither_height_column_is_refused_naming_both(tmp_path, db, sites_csv):
    path = tmp_path / "noheight.parquet"
    pq.write_table(table(2), path)
    result = CliRunner().invoke(app, ["ingest", str(path), "--sites", str(sites_csv), "--db", str(db)])
    assert result.exit_code == 2
    assert "noheight.parquet" in result.output
    assert "'altitude_m'" in result.output and "'pressure_altitude_ft'" in result.output
    assert query(db, "SELECT count(*) FROM plots") == [(0,)]


def test_plot_height_is_decided_in_one_place():
    # The run (alignment, clock offsets) and the report read heights through plot_height_m only.
    # (The alignment's call also passes where the radar saw the plot, for the height model's gradients.)
    for name in ("estimate/align/plots", "report/fragment_plots"):
        text = sqlfiles.load(name)
        assert "plot_height_m(p.altitude_m, p.pressure_altitude_ft" in text
        assert "p.altitude_m," not in text.replace("plot_height_m(p.altitude_m,", "")


def test_pressure_only_archive_from_the_simulator_ingests_and_runs(tmp_path):
    start = dt.datetime(2026, 1, 15, 6, 0, tzinfo=dt.timezone.utc)
    sim.simulate(tmp_path / "sim", start_time=start, seed=7, n_radars=5, hours=0.3, n_aircraft_concurrent=60)
    plots = pq.read_table(tmp_path / "sim" / "plots.parquet")
    # What a Mode C/S archive carries: pressure altitude in feet, no geometric height, no lat/lon.
    pressure_ft = pc.divide(plots["altitude_m"], FT_M)
    keep = [c for c in plots.column_names if c not in ("altitude_m", "lat_deg", "lon_deg")]
    modec = plots.select(keep).append_column("pressure_altitude_ft", pressure_ft)
    pq.write_table(modec, tmp_path / "modec.parquet")
    db = tmp_path / "modec.duckdb"
    summary = ingest(db, [str(tmp_path / "modec.parquet")], tmp_path / "sim" / "sites.csv")
    assert summary.rows_stored == plots.num_rows
    assert query(db, "SELECT count(*) FROM plots WHERE altitude_m IS NOT NULL OR height_source <> 'pressure (ISA)'"
                 ) == [(0,)]
    result = run_mod.run(db, RunSettings())
    assert result.status == "success"
    n_estimable, = query(db, "SELECT count(*) FROM radar_bias WHERE run_id = ? AND estimable", [result.run_id])[0]
    assert n_estimable >= 2


def test_version_1_store_migrates_keeping_its_plots(tmp_path):
    path = tmp_path / "v1.duckdb"
    con = duckdb.connect(str(path))
    version, init_sql = sqlfiles.migrations()[0]
    assert version == 1
    con.execute(init_sql)
    con.execute("INSERT INTO schema_version VALUES (1, now())")
    con.execute("INSERT INTO ingested_files VALUES (1, 'a.parquet', 1, 'x', 'parquet', 1, 1, 0, now()), "
                "(2, 'b.ast', 1, 'y', 'asterix', 1, 1, 0, now())")
    con.execute("INSERT INTO plots VALUES ('1', 'A', TIMESTAMP '2024-03-01 12:00:00', 5e4, 1, 9000, 50.4, 4.0, "
                "true, NULL, NULL, NULL, 1), ('1', 'B', TIMESTAMP '2024-03-01 12:00:00', 5e4, 1, 9000, 50.4, 4.0, "
                "true, NULL, NULL, NULL, 2)")
    con.close()
    con = store.connect(path)
    try:
        assert store.schema_version(con) == store.SCHEMA_VERSION
        assert con.execute("SELECT aircraft_id, altitude_m, pressure_altitude_ft, height_source, input_form "
                           "FROM plots ORDER BY 1").fetchall() == [
            ("A", 9000.0, None, "geometric", None), ("B", 9000.0, None, "geometric", "polar")]
        assert con.execute("SELECT plot_height_m(NULL, 35000.0), plot_height_m(10.0, 35000.0)").fetchall() == [
            (pytest.approx(10_668.0), 10.0)]
    finally:
        con.close()


def test_update_sites_refuses_plots_of_unknown_input_form(tmp_path):
    path = tmp_path / "v1.duckdb"
    test_version_1_store_migrates_keeping_its_plots(tmp_path)
    sites = tmp_path / "sites.csv"
    con = store.connect(path)
    con.execute("INSERT INTO sites VALUES ('1', 50.0, 4.0, 100.0, NULL, NULL, NULL, now())")
    con.close()
    sites.write_text("radar_id,lat_deg,lon_deg,height_m\n1,50.1,4.0,100.0\n")
    from pipeline.errors import InputError
    with pytest.raises(InputError, match=r"radar '1' moved, but 1 of its stored plots \(files 1\)"):
        ingest(path, [], sites, update_sites=True)
    assert query(path, "SELECT lat_deg FROM sites") == [(50.0,)]
