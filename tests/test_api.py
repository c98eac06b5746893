"""pipeline.api: the README's notebook example runs as written, the CLI and the API give identical
tables, the README's example queries answer, errors are the CLI's exception types, and stores
are created in (and report) the DuckDB 1.4 storage format."""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline import api
from pipeline.store import query as query_mod
from pipeline.store.db import storage_format
from pipeline import sim as simulate
from conftest import cli

README = Path(__file__).resolve().parents[1] / "README.md"
SMALL = dict(seed=11, n_radars=4, hours=0.25, n_aircraft_concurrent=50)


def readme_section(title: str) -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def notebook_example() -> str:
    section = readme_section("Python API (notebooks)")
    marker = section.index("<!-- notebook example")
    return re.search(r"```python\n(.*?)```", section[marker:], re.S).group(1)


def example_queries() -> list[str]:
    return re.findall(r"```sql\n(.*?)```", readme_section("Querying the results"), re.S)


@pytest.fixture(scope="module")
def notebook(tmp_path_factory):
    """A folder laid out as the example expects (archive/*.parquet, sites.csv), after the example ran."""
    folder = tmp_path_factory.mktemp("notebook")
    simulate.simulate(folder / "sim", **SMALL)
    (folder / "archive").mkdir()
    shutil.copy(folder / "sim" / "plots.parquet", folder / "archive" / "plots.parquet")
    shutil.copy(folder / "sim" / "sites.csv", folder / "sites.csv")
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        namespace: dict = {}
        exec(compile(notebook_example(), "README.md notebook example", "exec"), namespace)
    finally:
        os.chdir(cwd)
    return folder, namespace


def test_notebook_example_runs_as_written(notebook):
    folder, ns = notebook
    assert len(notebook_example().strip().splitlines()) <= 11          # "a ten-line example"
    assert ns["res"].status == "success" and ns["res"].run_id == 1
    biases = ns["biases"]
    assert list(biases.index) == ["R01", "R02", "R03", "R04"] and biases["estimable"].sum() >= 2
    assert list(ns["r01"]["run_id"]) == [1] and len(ns["pairs"]) > 0
    assert api.info(folder / "radalign.duckdb").readable_by_duckdb == "v1.4"


def test_cli_and_api_give_identical_tables(notebook, tmp_path):
    db = notebook[0] / "radalign.duckdb"
    tables = api.results(db)
    res = cli("export", "--db", db, "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    for name, table in tables.items():
        exported = pq.read_table(tmp_path / f"run1_{name}.parquet")
        assert exported.equals(table), name
    assert tables["radar_bias"].num_rows == 4 and tables["fragment"].num_rows > 0
    # sql and history: the same rows through the CLI's JSON as through the API's Arrow.
    for args, table in ((["sql", "SELECT * FROM latest_radar_bias ORDER BY radar_id"],
                         api.sql(db, "SELECT * FROM latest_radar_bias ORDER BY radar_id")),
                        (["history", "--radar", "R02"], api.history(db, radar="R02"))):
        res = cli(*args, "--db", db, "--format", "json")
        assert res.returncode == 0, res.stderr
        expected = [{k: query_mod._jsonable(v) for k, v in row.items()} for row in table.to_pylist()]
        assert json.loads(res.stdout) == expected


def test_readme_example_queries_answer(notebook):
    db = notebook[0] / "radalign.duckdb"
    queries = example_queries()
    assert len(queries) >= 6
    # The example's aircraft is a placeholder: take one that has fragments in this store.
    aircraft = api.sql(db, "SELECT aircraft_id FROM latest_fragment GROUP BY 1 ORDER BY count(*) DESC LIMIT 1")
    for q in queries:
        q = q.replace("'3C6586'", f"'{aircraft.column(0)[0].as_py()}'")
        table = api.sql(db, q)
        assert table.num_rows > 0, q
        res = cli("sql", "--db", db, q, "--format", "csv")          # and through the CLI, read-only checks included
        assert res.returncode == 0 and len(res.stdout.splitlines()) == table.num_rows + 1, (q, res.stderr)


def test_api_errors_are_the_cli_exception_types(notebook, tmp_path):
    db = notebook[0] / "radalign.duckdb"
    with pytest.raises(api.InputError, match="no_such_setting"):
        api.run(db, no_such_setting=1)
    with pytest.raises(api.InputError, match="read-only"):
        api.sql(db, "DELETE FROM runs")
    with pytest.raises(api.InputError, match="does not exist"):
        api.results(tmp_path / "missing.duckdb")
    with pytest.raises(api.InputError, match="no run 99"):
        api.results(db, 99)
    assert issubclass(api.StoreBusyError, api.RadalignError) and api.InputError("x").exit_code == 2


# ------------------------------------------------------------ storage format

def test_new_store_opens_in_duckdb_14_format_and_info_says_so(notebook):
    db = notebook[0] / "radalign.duckdb"
    fmt = storage_format(db)
    assert fmt.version_number == 67 and fmt.readable_by == "v1.4"
    res = cli("info", "--db", db, "--format", "json")
    assert res.returncode == 0, res.stderr
    facts = json.loads(res.stdout)
    assert facts["storage_version_number"] == 67 and facts["readable_by_duckdb"] == "v1.4"
    assert facts["schema_version"] >= 1 and facts["n_runs"] == 1 and facts["latest_successful_run_id"] == 1
    assert facts["n_plots"] == api.sql(db, "SELECT count(*) FROM plots").column(0)[0].as_py()
    res = cli("info", "--db", db)
    assert res.returncode == 0 and re.search(r"^readable_by_duckdb\s+v1\.4$", res.stdout, re.M)


def test_store_in_duckdb_2_format_keeps_working(tmp_path, monkeypatch):
    simulate.simulate(tmp_path / "sim", seed=2, n_radars=3, hours=0.1, n_aircraft_concurrent=20)
    db = tmp_path / "new-format.duckdb"
    monkeypatch.setenv("RADALIGN_STORAGE_VERSION", "latest")
    api.ingest(db, [tmp_path / "sim" / "plots.parquet"], sites=tmp_path / "sim" / "sites.csv")
    monkeypatch.delenv("RADALIGN_STORAGE_VERSION")
    fmt = storage_format(db)
    assert fmt.version_number > 67 and fmt.readable_by.startswith("newer than v1.4")
    # Opened again (read-write, with the default setting): it keeps its format and works.
    api.ingest(db, [tmp_path / "sim" / "plots.parquet"], sites=tmp_path / "sim" / "sites.csv")
    assert storage_format(db).version_number == fmt.version_number
    info = api.info(db)
    assert info.n_plots > 0 and info.storage_version_number == fmt.version_number


def test_bad_storage_version_setting_is_refused(tmp_path, monkeypatch):
    from pipeline.store.db import connect
    monkeypatch.setenv("RADALIGN_STORAGE_VERSION", "1.4")
    with pytest.raises(api.InputError, match="RADALIGN_STORAGE_VERSION='1.4': expected a DuckDB version"):
        connect(tmp_path / "y.duckdb")
    assert not (tmp_path / "y.duckdb").exists()
