"""`radalign sql` is read-only in fact: each statement of issue 12 §1 exits 2 and writes no file.

Reading other files stays allowed; results stream (CSV/JSON) and the table
format stops at --limit and says how many rows it left out.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.errors import InputError
from pipeline.store import query as query_mod, sqlguard
from conftest import cli, simulated_run_store

SMALL = dict(seed=3, n_radars=4, hours=0.2, n_aircraft_concurrent=40)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    folder = tmp_path_factory.mktemp("query")
    return simulated_run_store(folder, SMALL), folder / "sim" / "plots.parquet"


@pytest.fixture
def db(base, tmp_path):
    path = tmp_path / "radalign.duckdb"
    shutil.copy(base[0], path)
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# Each statement of the issue, with the file it would write ({out} is a fresh folder).
WRITERS = [
    ("EXPLAIN ANALYZE COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "EXPLAIN ANALYZE"),
    ("EXPLAIN ANALYZE COPY plots TO '{out}/p.parquet' (FORMAT parquet)", "p.parquet", "EXPLAIN ANALYZE"),
    ("explain analyse copy (select 1) to '{out}/x.csv'", "x.csv", "EXPLAIN ANALYZE"),
    ("EXPLAIN /* c */ ANALYZE COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "EXPLAIN ANALYZE"),
    ("/* c */\nEXPLAIN\nANALYZE COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "EXPLAIN ANALYZE"),
    ("EXPLAIN (ANALYZE, FORMAT json) COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "EXPLAIN (ANALYZE)"),
    ("SET log_query_path='{out}/l.txt'; SELECT 1", "l.txt", "more than one statement"),
    ("SET log_query_path='{out}/l.txt'", "l.txt", "SET statement"),
    ("PRAGMA enable_profiling='json'; PRAGMA profiling_output='{out}/p.json'; SELECT 1", "p.json",
     "more than one statement"),
    ("PRAGMA profiling_output='{out}/p.json'", "p.json", "PRAGMA"),
    ("CALL enable_logging(storage='file', storage_path='{out}/logs')", "logs", "CALL statement"),
    ("SELECT * FROM enable_logging(storage='file', storage_path='{out}/logs')", "logs", "enable_logging()"),
    ("SELECT * FROM enable_profiling()", None, "enable_profiling()"),
    ("EXPLAIN ANALYZE LOAD parquet", None, "EXPLAIN ANALYZE"),
    ("EXPLAIN ANALYZE INSTALL httpfs", None, "EXPLAIN ANALYZE"),
    ("INSTALL httpfs", None, "INSTALL (LOAD) statement"),
    ("SET threads=64", None, "SET statement"),
    ("SET memory_limit='1TB'", None, "SET statement"),
    ("RESET threads", None, "RESET (SET) statement"),
    ("CALL checkpoint()", None, "CALL statement"),
    ("CHECKPOINT", None, "CHECKPOINT (CALL) statement"),
    ("SELECT * FROM checkpoint()", None, "checkpoint()"),
    ("SELECT (SELECT count(*) FROM force_checkpoint())", None, "force_checkpoint()"),
    ("WITH x AS (SELECT * FROM checkpoint()) SELECT * FROM x", None, "checkpoint()"),
    ("SUMMARIZE SELECT * FROM checkpoint()", None, "checkpoint()"),
    ("SELECT * FROM query('SELECT 1')", None, "query()"),
    ("SELECT write_log('x')", None, "write_log()"),
    ("SELECT list_transform([1], x -> write_log(x))", None, "write_log()"),
    ("COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "COPY statement"),
    ("EXPLAIN COPY (SELECT 1) TO '{out}/x.csv'", "x.csv", "COPY statement"),
    ("EXPORT DATABASE '{out}/exp'", "exp", "EXPORT statement"),
    ("ATTACH '{out}/o.duckdb' AS o", "o.duckdb", "ATTACH statement"),
    ("PIVOT plots ON radar_id", None, "PIVOT (MULTI) statement"),
    ("SELECT 1; SELECT 2", None, "more than one statement (SELECT, SELECT)"),
]


@pytest.mark.parametrize("statement,written,named", WRITERS, ids=[w[0][:50] for w in WRITERS])
def test_statement_refused_and_nothing_written(db, tmp_path, statement, written, named):
    out = tmp_path / "out"
    out.mkdir()
    before = digest(db)
    res = cli("sql", "--db", db, statement.format(out=out), cwd=tmp_path)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert res.stderr.startswith("Error: `radalign sql` is read-only: ") and named in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""
    assert list(out.iterdir()) == [], "a file was written"
    assert digest(db) == before


def test_no_extension_is_installed_or_loaded_by_itself(db):
    # With auto-install on, DuckDB would try to download httpfs here.
    res = cli("sql", "--db", db, "SELECT * FROM read_csv('https://example.invalid/x.csv')")
    assert res.returncode == 2 and "requires the extension httpfs" in res.stderr, res.stderr
    assert "download" not in res.stderr.lower()


def test_configuration_is_locked(db):
    """A path around the statement check still cannot change a setting."""
    con = query_mod.open_for_queries(db)
    try:
        for sql in ("SET threads = 64", "SET log_query_path = '/tmp/never.txt'",
                    "CALL enable_logging(storage='file', storage_path='/tmp/never')"):
            with pytest.raises(duckdb.Error, match="locked"):
                con.execute(sql)
        settings = dict(con.execute("SELECT name, value FROM duckdb_settings() WHERE name IN "
                                    "('autoinstall_known_extensions', 'autoload_known_extensions', "
                                    "'lock_configuration')").fetchall())
        assert settings == {"autoinstall_known_extensions": "false", "autoload_known_extensions": "false",
                            "lock_configuration": "true"}
    finally:
        con.close()


@pytest.mark.parametrize("statement", [
    "SELECT radar_id FROM latest_radar_bias", "WITH x AS (SELECT 1 AS a) SELECT * FROM x",
    "VALUES (1), (2)", "TABLE sites", "FROM sites SELECT radar_id", "DESCRIBE plots", "SHOW TABLES",
    "SUMMARIZE sites", "EXPLAIN SELECT * FROM plots", "EXPLAIN (FORMAT json) SELECT 1",
    "EXPLAIN (SELECT 1)", "EXPLAIN /* a */ (FORMAT json) SELECT 1",
    "SELECT * FROM duckdb_settings() WHERE name = 'threads'", "SELECT 1;",
])
def test_reading_statements_run(db, statement):
    table = query_mod.read_query(db, statement)
    assert table.num_columns >= 1


def test_reading_other_files_is_allowed(db, base):
    plots = base[1]
    q = (f"SELECT count(*) AS n FROM read_parquet('{plots}') p "
         f"JOIN latest_radar_bias b USING (radar_id)")
    res = cli("sql", "--db", db, q, "--format", "csv")
    assert res.returncode == 0, res.stderr
    assert int(res.stdout.splitlines()[1]) == pq.read_metadata(plots).num_rows


def test_every_table_function_is_reviewed():
    """A DuckDB upgrade that brings a new table function: it stays refused until listed here."""
    con = duckdb.connect()
    names = {r[0] for r in con.execute("SELECT DISTINCT function_name FROM duckdb_functions() "
                                       "WHERE function_type IN ('table', 'table_macro')").fetchall()}
    con.close()
    assert not sqlguard.ALLOWED_TABLE_FUNCTIONS & set(sqlguard.REFUSED_TABLE_FUNCTIONS)
    unreviewed = names - sqlguard.ALLOWED_TABLE_FUNCTIONS - set(sqlguard.REFUSED_TABLE_FUNCTIONS)
    assert not unreviewed, f"review these table functions for sqlguard: {sorted(unreviewed)}"


# ------------------------------------------------------------ output

def test_csv_and_json_stream_every_row(db):
    n = query_mod.read_query(db, "SELECT count(*) AS n FROM plots").column("n")[0].as_py()
    res = cli("sql", "--db", db, "SELECT * FROM plots ORDER BY time", "--format", "csv")
    assert res.returncode == 0, res.stderr
    rows = list(csv.reader(io.StringIO(res.stdout)))
    assert len(rows) == n + 1 and rows[0][:3] == ["radar_id", "aircraft_id", "time"]
    res = cli("sql", "--db", db, "SELECT * FROM plots", "--format", "json")
    assert res.returncode == 0, res.stderr
    assert len(json.loads(res.stdout)) == n


def test_csv_quotes_only_when_needed_and_writes_nested_values():
    reader = pa.table({"id": ["a", "b,c", 'say "hi"'], "xs": [None, [1, 2], []],
                       "t": pa.array([0, 1, None], pa.timestamp("us"))}).to_reader(max_chunksize=1)
    out = io.BytesIO()
    assert query_mod.write_batches(reader, out, fmt="csv") == 3
    text = out.getvalue().decode()
    assert text.splitlines()[:2] == ["id,xs,t", "a,,1970-01-01 00:00:00.000000"]      # no quotes needed
    assert list(csv.reader(io.StringIO(text)))[2:] == [["b,c", "[1, 2]", "1970-01-01 00:00:00.000001"],
                                                      ['say "hi"', "[]", ""]]


def test_table_format_stops_at_limit_and_says_so(db):
    n = query_mod.read_query(db, "SELECT count(*) AS n FROM plots").column("n")[0].as_py()
    res = cli("sql", "--db", db, "SELECT radar_id, time FROM plots", "--limit", "5")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 2 + 5 + 1
    assert lines[-1] == (f"({n} rows; the first 5 shown, {n - 5} left out: use --limit N, "
                         f"or --format csv for all)")
    res = cli("sql", "--db", db, "SELECT radar_id FROM sites")
    assert res.stdout.splitlines()[-1] == "(4 rows)"


def test_sql_errors_while_reading_are_input_errors(db):
    with pytest.raises(InputError, match="SQL error"):
        query_mod.read_query(db, "SELECT CAST('x' || radar_id AS INTEGER) FROM plots")


def test_a_reader_that_stops_early_ends_the_command_quietly(db):
    """`radalign sql ... --format csv | head -1`: exit 0, no traceback (before: exit 1)."""
    import subprocess
    from conftest import RADALIGN
    proc = subprocess.Popen([RADALIGN, "sql", "--db", str(db), "SELECT * FROM plots, range(20)", "--format", "csv"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith(b"radar_id,")
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0 and "Traceback" not in err and "Error" not in err, err


def test_json_values_are_json():
    import datetime as dt
    import decimal
    table = pa.table({"t": pa.array([dt.datetime(2026, 1, 15, 6, 0, 0, 250000), dt.datetime(2026, 1, 15), None]),
                      "x": [float("nan"), float("inf"), 1.5], "d": pa.array([decimal.Decimal("1.25"), None, None]),
                      "xs": [[1, 2], None, []], "s": ["a", None, "é"]})
    out = io.BytesIO()
    assert query_mod.write_batches(table.to_reader(max_chunksize=2), out, fmt="json") == 3
    assert json.loads(out.getvalue()) == [
        {"t": "2026-01-15T06:00:00.250000", "x": None, "d": 1.25, "xs": [1, 2], "s": "a"},
        {"t": "2026-01-15T00:00:00", "x": None, "d": None, "xs": None, "s": None},
        {"t": None, "x": 1.5, "d": None, "xs": [], "s": "é"}]
