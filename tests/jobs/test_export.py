"""`radalign export` (Parquet/CSV): every table a run writes, the ADS-B reference's included."""
from __future__ import annotations

import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from adsb_fixtures import simulated_adsb_store
from pipeline import results
from pipeline import run as run_mod
from pipeline.jobs import export as export_mod
from pipeline.settings import RunSettings
from pipeline.store.db import connect

SIM = dict(seed=6, n_radars=4, hours=0.1, n_aircraft_concurrent=40, realistic=True)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store with run 1 --reference network and run 2 --reference adsb."""
    db = simulated_adsb_store(tmp_path_factory.mktemp("export"), SIM)
    assert run_mod.run(db, RunSettings()).status == "success"
    assert run_mod.run(db, RunSettings(reference="adsb")).status == "success"
    return db


def _rows(db, table, run_id):
    con = connect(db, read_only=True)
    try:
        return con.sql(f"SELECT * FROM {table} WHERE run_id = ?", params=[run_id]).to_arrow_table()
    finally:
        con.close()


def test_export_lists_every_table_a_run_writes():
    assert set(export_mod.RESULT_TABLES) == set(results.RESULT_TABLES) | {"alerts"}


def test_adsb_residual_and_height_model_exported(store, tmp_path):
    written = export_mod.export_run(store, tmp_path)              # the latest run: run 2, ADS-B
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {p.name for p in written}
    assert names == ({f"run2_{t}.parquet" for t in export_mod.RESULT_TABLES}
                     | {f"run2_{t}.csv" for t in export_mod.CSV_TABLES})
    residual = pq.read_table(tmp_path / "run2_adsb_residual.parquet")
    assert residual.equals(_rows(store, "adsb_residual", 2))
    assert residual.num_rows == 4                                  # every radar sees ADS-B aircraft
    before, after = (residual.column(f"range_rms_{w}_m").to_numpy() for w in ("before", "after"))
    assert (after < before).all() and (after < 100.0).all()        # the correction removes the biases
    model = pq.read_table(tmp_path / "run2_height_model.parquet")
    assert model.equals(_rows(store, "height_model", 2))
    assert {"qnh_hpa", "isa_deviation_k"} <= set(model.column("parameter").to_pylist())
    # the CSVs hold the same values
    csv = pacsv.read_csv(tmp_path / "run2_adsb_residual.csv")
    assert csv.column("radar_id").to_pylist() == residual.column("radar_id").to_pylist()
    assert csv.column("range_rms_after_m").to_pylist() == pytest.approx(list(after), rel=1e-12)
    csv = pacsv.read_csv(tmp_path / "run2_height_model.csv")
    assert csv.column("value").to_pylist() == pytest.approx(model.column("value").to_pylist(), rel=1e-12)


def test_network_run_exports_an_empty_adsb_residual(store, tmp_path):
    written = export_mod.export_run(store, tmp_path, 1)
    assert tmp_path / "run1_adsb_residual.parquet" in written
    residual = pq.read_table(tmp_path / "run1_adsb_residual.parquet")
    assert residual.num_rows == 0 and residual.schema.equals(_rows(store, "adsb_residual", 2).schema)
    assert pq.read_table(tmp_path / "run1_height_model.parquet").num_rows > 0
