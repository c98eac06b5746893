"""A run's final write: the stored rows are those of its result tables (alignment_pair, a view
since schema 10, derives its per-radar columns from fragment_radar to the last bit)."""
from __future__ import annotations

import shutil

import numpy as np
import pyarrow as pa
import pytest

from conftest import simulated_store
from pipeline import results, run as run_mod
from pipeline.estimate import align as align_mod
from pipeline.settings import RunSettings
from pipeline.store.db import connect


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return simulated_store(tmp_path_factory.mktemp("finish"), {"seed": 4, "n_radars": 6, "hours": 0.25})


def _view_columns(out):
    """alignment_pair's per-radar columns as the run computed them (before schema 10 they were
    stored so): the view must derive these from fragment_radar to the bit."""
    al = out.alignment
    fid, ga, gb = align_mod.pairs(al)
    return {"d_var_m2": al.g_sigma_y[ga] ** 2 + al.g_sigma_y[gb] ** 2, "n_a": al.g_n[ga].astype(np.int64),
            "n_b": al.g_n[gb].astype(np.int64), "range_a_m": al.g_polar[ga, 0], "azimuth_a_deg": al.g_polar[ga, 1],
            "h_a_m": al.g_polar[ga, 2], "range_b_m": al.g_polar[gb, 0], "azimuth_b_deg": al.g_polar[gb, 1],
            "h_b_m": al.g_polar[gb, 2], "residual_m": al.g_y[ga] - al.g_y[gb]}


def test_a_run_stores_the_rows_of_its_result_tables(small, tmp_path):
    copy = tmp_path / "run.duckdb"
    shutil.copy(small, copy)
    res = run_mod.run(copy, RunSettings())
    expected = results.result_tables(res.run_id, res.output)
    assert expected["alignment_pair"].num_rows > 100 and expected["fragment_radar"].num_rows > 100
    # The table carries what is stored per pair; the rest comes from fragment_radar through the view.
    assert expected["alignment_pair"].column_names == list(results.STORED_AS["alignment_pair"][1])
    derived = _view_columns(res.output)
    pair_table = expected["alignment_pair"]
    for name, values in derived.items():
        pair_table = pair_table.append_column(name, pa.array(values))
    expected["alignment_pair"] = pair_table
    con = connect(copy, read_only=True)
    try:
        for name, table in expected.items():
            cols = ", ".join(table.column_names)      # names from the result tables, not from input
            stored = con.execute(f"SELECT {cols} FROM {name} WHERE run_id = ?", [res.run_id]).fetchall()
            assert len(stored) == table.num_rows, name
            rows = [tuple(r.values()) for r in table.to_pylist()]
            if name == "alignment_pair":
                rows.sort(key=lambda r: r[1:4])       # the view's order: fragment, radar pair
            assert stored == rows, name
        # Only the per-pair columns are stored for it.
        stored_cols = [r[0] for r in con.execute("DESCRIBE alignment_pair_data").fetchall()]
        assert stored_cols == list(results.STORED_AS["alignment_pair"][1])
        view_cols = [r[0] for r in con.execute("DESCRIBE alignment_pair").fetchall()]
        assert sorted(view_cols) == sorted(stored_cols + list(derived))
    finally:
        con.close()


def test_pairs_of_groups_in_order_are_those_of_the_sorted_groups():
    """align.pairs skips its sort when the groups come in (fragment, radar) order: the same pairs."""
    from types import SimpleNamespace
    rng = np.random.default_rng(8)
    n_frag = 400
    keys = np.unique(rng.integers(0, n_frag, 3000) * 16 + rng.integers(0, 12, 3000))
    fid, radar = (keys // 16).astype(np.int64), (keys % 16).astype(np.int16)
    used = rng.random(len(keys)) < 0.8
    in_order = SimpleNamespace(g_fid=fid, g_radar=radar, g_used=used)
    shuffle = rng.permutation(len(keys))
    shuffled = SimpleNamespace(g_fid=fid[shuffle], g_radar=radar[shuffle], g_used=used[shuffle])
    f1, a1, b1 = align_mod.pairs(in_order)
    f2, a2, b2 = align_mod.pairs(shuffled)
    assert len(f1) > 1000
    assert np.array_equal(f1, f2)
    # the same groups (by fragment and radar) in the same pair order
    assert np.array_equal(radar[a1], shuffled.g_radar[a2]) and np.array_equal(radar[b1], shuffled.g_radar[b2])
    assert np.array_equal(a1, shuffle[a2]) and np.array_equal(b1, shuffle[b2])
    assert (radar[a1] < radar[b1]).all() and np.array_equal(fid[a1], f1) and np.array_equal(fid[b1], f1)


def test_a_final_write_is_all_or_nothing_and_leaves_no_wal(small, tmp_path):
    """A run's results go into the file (no WAL left for the next open to replay), the whole of
    them or nothing: a final write that fails at its last table stores none of the run's rows."""
    copy = tmp_path / "run.duckdb"
    shutil.copy(small, copy)
    res = run_mod.run(copy, RunSettings())
    assert not (tmp_path / "run.duckdb.wal").exists()
    n_before = {t: _count(copy, t) for t in ("fragment_radar", "alignment_pair_data", "radar_bias")}
    # A second final write of the same run's tables under a new run id, failing at its last statement.
    run_id = run_mod.start_run(copy, RunSettings())
    tables = results.result_tables(run_id, res.output)
    tables["run_iterations"] = tables["run_iterations"].drop_columns(["iteration"])   # NOT NULL column missing
    with pytest.raises(Exception):
        run_mod.finish_run(copy, run_id, "success", tables=tables)
    assert {t: _count(copy, t) for t in n_before} == n_before
    assert _count(copy, "runs WHERE status = 'running'") == 1
    assert not (tmp_path / "run.duckdb.wal").exists()


def _count(db, table: str) -> int:
    con = connect(db, read_only=True)
    try:
        return con.execute(f"SELECT count(*) FROM {table}").fetchall()[0][0]
    finally:
        con.close()


def _pair_rows(run_id: int, n_rows: int, seed: int) -> pa.Table:
    """An alignment_pair result table of ``n_rows`` random pairs, in no sorted order."""
    rng = np.random.default_rng(seed)
    radars = np.array([f"R{i:02d}" for i in range(12)])
    return pa.table({
        "run_id": pa.array(np.full(n_rows, run_id, np.int32)),
        "fragment_id": pa.array(rng.permutation(n_rows).astype(np.int64)),
        "radar_a": pa.array(radars[rng.integers(0, 12, n_rows)]),
        "radar_b": pa.array(radars[rng.integers(0, 12, n_rows)]),
        "d_m": pa.array(rng.normal(0.0, 150.0, n_rows)),
        "normal_north": pa.array(np.sin(rng.uniform(0.0, 2 * np.pi, n_rows))),
        "normal_east": pa.array(rng.normal(size=n_rows)),
    })


def test_large_tables_inserted_on_threads_store_the_same_rows_in_the_same_order(tmp_path):
    """insert_result_tables(threads=2) writes a table of more than two row groups on two DuckDB threads:
    the stored rows, in storage order, are those of the table and of a one-thread insert, and the
    connection is left at its own setting (one thread)."""
    n_rows = 2 * results.ROW_GROUP_ROWS + 12_345
    table = _pair_rows(1, n_rows, seed=3)
    stored = {}
    for threads in (None, 2):
        db = tmp_path / f"threads-{threads}.duckdb"
        con = connect(db, config={"threads": 1})
        try:
            con.execute("BEGIN TRANSACTION")
            results.insert_result_tables(con, {"alignment_pair": table}, threads=threads)
            assert con.execute("SELECT current_setting('threads')").fetchall()[0][0] == 1
            con.execute("COMMIT")
        finally:
            con.close()
        con = connect(db, read_only=True)
        try:
            stored[threads] = con.sql("SELECT * FROM alignment_pair_data ORDER BY rowid").to_arrow_table()
        finally:
            con.close()
    assert stored[None].num_rows == n_rows
    assert stored[None].equals(table) and stored[2].equals(table)


def test_a_failed_final_write_of_large_tables_stores_nothing(tmp_path):
    """The row groups a threaded insert writes before COMMIT are the transaction's: a final write
    that fails after them stores none of its rows and leaves no WAL; the store stays writable."""
    db = tmp_path / "store.duckdb"
    connect(db).close()
    run_id = run_mod.start_run(db, RunSettings())
    broken = results.iteration_table(run_id, type("Out", (), {"iterations": [
        {"iteration": 1, "cost": 1.0, "residual_rms_m": 1.0, "max_azimuth_step_deg": 0.0,
         "max_range_step_m": 0.0, "fragments_used": 1, "fragment_radars_used": 2}]})())
    broken = broken.drop_columns(["iteration"])                     # NOT NULL column missing
    big = _pair_rows(run_id, 3 * results.ROW_GROUP_ROWS, seed=5)
    with pytest.raises(Exception):
        run_mod.finish_run(db, run_id, "success", tables={"alignment_pair": big, "run_iterations": broken})
    assert not (tmp_path / "store.duckdb.wal").exists()
    assert _count(db, "alignment_pair_data") == 0
    assert _count(db, "runs WHERE status = 'running'") == 1
    # The same run's write without the broken table stores all of it.
    run_mod.finish_run(db, run_id, "success", tables={"alignment_pair": big})
    assert _count(db, "alignment_pair_data") == big.num_rows
    assert _count(db, "runs WHERE status = 'success'") == 1


def test_threaded_insert_restores_the_connections_thread_setting(tmp_path):
    """insert_result_tables(threads=...) leaves a connection of three threads at three, also when an
    insert fails."""
    con = connect(tmp_path / "store.duckdb", config={"threads": 3})
    try:
        con.execute("BEGIN TRANSACTION")
        results.insert_result_tables(con, {"alignment_pair": _pair_rows(1, 1_000, seed=7)}, threads=2)
        assert con.execute("SELECT current_setting('threads')").fetchall()[0][0] == 3
        with pytest.raises(ValueError):
            results.insert_result_tables(con, {"not_a_result": _pair_rows(1, 10, seed=8)}, threads=2)
        assert con.execute("SELECT current_setting('threads')").fetchall()[0][0] == 3
        con.execute("ROLLBACK")
    finally:
        con.close()
