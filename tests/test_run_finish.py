"""A run's final write: the result tables built on a thread while the clock stage computes equal
those built afterwards, and the stored rows are theirs."""
from __future__ import annotations

import pickle
import shutil

import pytest

from conftest import simulated_store
from pipeline import results, run as run_mod
from pipeline.settings import RunSettings
from pipeline.store.db import connect


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    db = simulated_store(tmp_path_factory.mktemp("finish"), {"seed": 4, "n_radars": 6, "hours": 0.25})
    settings = RunSettings()
    con = connect(db, read_only=True)
    try:
        out = run_mod.calibrate(con, run_mod.measured_network(con, settings), settings, run_id=7)
    finally:
        con.close()
    return db, out


def _equal(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for name in a:
        assert a[name].num_rows == b[name].num_rows, name
        assert a[name].equals(b[name]), name


def test_tables_built_during_the_clock_stage_equal_those_built_after(small):
    _, out = small
    assert out.prepared is not None and out.prepared.run_id == 7
    threaded = results.result_tables(7, out)
    assert threaded["alignment_pair"].num_rows > 100 and threaded["fragment_radar"].num_rows > 100
    after = results.result_tables(7, results.RunOutput(**{**vars(out), "prepared": None}))
    _equal(threaded, after)
    # Asked for another run_id, the prepared tables (labelled 7) are not used.
    other = results.result_tables(8, out)
    assert set(other["fragment"].column("run_id").to_pylist()) == {8}
    # A pickled output (a Dask worker's) carries no thread and builds its tables itself.
    again = pickle.loads(pickle.dumps(out))
    assert again.prepared is None
    _equal(results.result_tables(7, again), threaded)


def test_a_run_stores_the_rows_of_the_tables(small, tmp_path):
    db, _ = small
    copy = tmp_path / "run.duckdb"
    shutil.copy(db, copy)
    res = run_mod.run(copy, RunSettings())
    expected = results.result_tables(res.run_id, results.RunOutput(**{**vars(res.output), "prepared": None}))
    con = connect(copy, read_only=True)
    try:
        for name, table in expected.items():
            cols = ", ".join(table.column_names)      # names from the result tables, not from input
            stored = con.execute(f"SELECT {cols} FROM {name} WHERE run_id = ?", [res.run_id]).fetchall()
            assert len(stored) == table.num_rows, name
            rows = [tuple(r.values()) for r in table.to_pylist()]
            if name == "alignment_pair":
                # A view (schema 10): its derived columns equal the run's to the last bit, ordered
                # by fragment and radar pair.
                rows.sort(key=lambda r: r[1:4])
            assert stored == rows, name
    finally:
        con.close()
