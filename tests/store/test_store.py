"""Tests of the store (pipeline.store.db) and of finding the SQL files (pipeline.store.sqlfiles)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import duckdb
import pytest

import pipeline
from pipeline.store import sqlfiles
from pipeline.store import db as store
from pipeline.errors import InputError, StoreBusyError

REPO = Path(pipeline.__file__).resolve().parent.parent
TABLES = {"schema_version", "sites", "ingested_files", "plots", "rejected_plots", "runs", "run_iterations",
          "radar_bias", "radar_noise", "radar_time_offset", "pair_time_offset", "fragment",
          "fragment_radar", "alignment_pair_data", "alerts", "height_model", "adsb_reports",
          "rejected_adsb_reports", "aircraft_range_offset"}
VIEWS = {"latest_run", "latest_radar_bias", "latest_radar_time_offset", "latest_pair_time_offset",
         "radar_bias_history", "latest_height_model", "latest_aircraft_range_offset", "alignment_pair",
         "latest_alignment_pair"}


def _tables(con, kind):
    return {r[0] for r in con.execute(
        "SELECT table_name FROM information_schema.tables WHERE table_type = ?", [kind]).fetchall()}


def test_schema_created_on_first_use(tmp_path):
    path = tmp_path / "new.duckdb"
    assert not path.exists()
    con = store.connect(path)
    try:
        assert path.exists()
        assert TABLES <= _tables(con, "BASE TABLE")
        assert VIEWS <= _tables(con, "VIEW")
        rows = con.execute("SELECT version, applied_at FROM schema_version").fetchall()
        assert [r[0] for r in rows] == [v for v, _ in sqlfiles.migrations()]
        assert rows[-1][0] == store.schema_version(con) == store.SCHEMA_VERSION
        assert con.execute("SELECT current_setting('TimeZone')").fetchall()[0][0] == "UTC"
    finally:
        con.close()


def test_reopening_does_not_reapply(tmp_path, monkeypatch):
    path = tmp_path / "s.duckdb"
    con = store.connect(path)
    first = con.execute("SELECT version, applied_at FROM schema_version").fetchall()
    con.execute("INSERT INTO sites VALUES ('R1', 50, 4, 100, NULL, NULL, NULL, now())")
    con.close()
    applied = []
    real = sqlfiles.migrations
    monkeypatch.setattr(sqlfiles, "migrations", lambda: applied.append(1) or real())
    con = store.connect(path)
    try:
        assert con.execute("SELECT version, applied_at FROM schema_version").fetchall() == first
        assert con.execute("SELECT radar_id FROM sites").fetchall() == [("R1",)]
        assert store.migrate(con) == store.SCHEMA_VERSION
        assert con.execute("SELECT count(*) FROM schema_version").fetchall() == [(len(real()),)]
    finally:
        con.close()
    assert applied                      # the migrations were looked at, and none applied


def test_a_current_store_opens_without_the_migrations_and_an_older_one_is_migrated(tmp_path, monkeypatch):
    path = tmp_path / "s.duckdb"
    store.connect(path).close()
    real = sqlfiles.migrations
    monkeypatch.setattr(sqlfiles, "migrations", lambda: pytest.fail("a current store read the migrations"))
    for read_only in (False, True):
        store.connect(path, read_only=read_only).close()
    # A store one version back: the next write open applies the newest migration.
    older = tmp_path / "older.duckdb"
    con = duckdb.connect(str(older))
    for version, sql in real()[:-1]:
        con.execute(sql)
        con.execute("INSERT INTO schema_version VALUES (?, now())", [version])
    con.close()
    looked = []
    monkeypatch.setattr(sqlfiles, "migrations", lambda: looked.append(1) or real())
    con = store.connect(older)
    try:
        assert looked
        assert [r[0] for r in con.execute("SELECT version FROM schema_version ORDER BY version").fetchall()] \
            == [v for v, _ in real()]
    finally:
        con.close()


def test_read_only_open(tmp_path):
    path = tmp_path / "s.duckdb"
    store.connect(path).close()
    con = store.connect(path, read_only=True)
    try:
        assert con.execute("SELECT max(version) FROM schema_version").fetchall() == [(store.SCHEMA_VERSION,)]
        with pytest.raises(duckdb.Error):
            con.execute("INSERT INTO schema_version VALUES (9, now())")
    finally:
        con.close()


def test_read_only_open_of_a_missing_file_is_input_error(tmp_path):
    path = tmp_path / "missing.duckdb"
    with pytest.raises(InputError, match="missing.duckdb"):
        store.connect(path, read_only=True)
    assert not path.exists()


def test_read_only_open_of_a_foreign_duckdb_file(tmp_path):
    path = tmp_path / "other.duckdb"
    con = duckdb.connect(str(path))
    con.execute("CREATE TABLE t (x INTEGER)")
    con.close()
    with pytest.raises(InputError, match="not a radalign database"):
        store.connect(path, read_only=True)


def _bump_version(path, version):
    con = store.connect(path)
    con.execute("INSERT INTO schema_version VALUES (?, now())", [version])
    con.close()


def _other_process_can_write(path) -> bool:
    code = f"import duckdb; duckdb.connect({str(path)!r}).close()"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60).returncode == 0


def test_newer_schema_version_is_refused(tmp_path):
    path = tmp_path / "future.duckdb"
    _bump_version(path, store.SCHEMA_VERSION + 1)
    for read_only in (False, True):
        with pytest.raises(InputError) as err:
            store.connect(path, read_only=read_only)
        msg = str(err.value)
        assert "future.duckdb" in msg and f"schema version {store.SCHEMA_VERSION + 1}" in msg and "upgrade" in msg
    # Nothing was applied, and the refused open did not keep the file open (locked).
    con = duckdb.connect(str(path), read_only=True)
    assert con.execute("SELECT version FROM schema_version ORDER BY 1").fetchall() == \
        [(v,) for v, _ in sqlfiles.migrations()] + [(store.SCHEMA_VERSION + 1,)]
    con.close()
    assert _other_process_can_write(path)


def test_locked_store_is_busy_error(tmp_path):
    path = tmp_path / "locked.duckdb"
    store.connect(path).close()
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import duckdb, sys, time; c = duckdb.connect({str(path)!r}); "
                               "print('ok', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "ok"
        with pytest.raises(StoreBusyError, match="locked"):
            store.connect(path, wait_s=0.3)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    store.connect(path).close()


def test_transaction_rolls_back_on_error(tmp_path):
    con = store.connect(tmp_path / "t.duckdb")
    try:
        with pytest.raises(RuntimeError):
            with store.transaction(con):
                con.execute("INSERT INTO sites VALUES ('R1', 50, 4, 100, NULL, NULL, NULL, now())")
                raise RuntimeError("boom")
        assert con.execute("SELECT count(*) FROM sites").fetchall() == [(0,)]
        with store.transaction(con):
            con.execute("INSERT INTO sites VALUES ('R1', 50, 4, 100, NULL, NULL, NULL, now())")
        assert con.execute("SELECT count(*) FROM sites").fetchall() == [(1,)]
    finally:
        con.close()


def test_sqlfiles_from_checkout():
    assert sqlfiles.sql_root() == REPO / "sql"
    assert "CREATE TABLE IF NOT EXISTS plots" in sqlfiles.load("store/schema/001_init")
    assert "src_canon" in sqlfiles.load("store/ingest/canonical")
    versions = [v for v, _ in sqlfiles.migrations()]
    assert versions == sorted(versions) and versions[0] == 1 and versions[-1] == store.SCHEMA_VERSION
    with pytest.raises(FileNotFoundError, match="no_such_file"):
        sqlfiles.load("store/ingest/no_such_file")


def _pip_install_target(src: Path, target: Path) -> subprocess.CompletedProcess:
    base = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target)]
    done = subprocess.run(base + ["--no-build-isolation", str(src)], capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        # The venv may lack the build backend (setuptools>=68, wheel): let pip bring it.
        shutil.rmtree(target, ignore_errors=True)
        done = subprocess.run(base + [str(src)], capture_output=True, text=True, timeout=300)
    return done


def test_sql_files_found_from_an_installed_wheel(tmp_path):
    """pip-installs the project into a folder (~5 s with pip's cache warm) and imports it from there."""
    # Build from a copy of the project, so that pip's in-tree build/ folder is not
    # left in the work tree (nor a stale one there used).
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", "tests",
        "benchmarks", "*.duckdb", "demo-out", "out"))
    target = tmp_path / "site"
    done = _pip_install_target(src, target)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (target / "pipeline" / "sql" / "store" / "schema" / "001_init.sql").is_file()
    # Every SQL file of the checkout ships in the wheel (sub-folders included).
    shipped = {p.relative_to(target / "pipeline" / "sql") for p in (target / "pipeline" / "sql").rglob("*.sql")}
    assert {p.relative_to(REPO / "sql") for p in (REPO / "sql").rglob("*.sql")} <= shipped
    # Some other distribution's top-level package "sql" beside ours must not be taken
    # for radalign's SQL files.
    (target / "sql").mkdir()
    (target / "sql" / "__init__.py").write_text("")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    probe = textwrap.dedent("""
        import json
        import pipeline, pipeline.store.sqlfiles as s
        root = s.sql_root()
        print(json.dumps({
            "pipeline": pipeline.__file__, "root": str(root),
            "init": "CREATE TABLE IF NOT EXISTS plots" in s.load("store/schema/001_init"),
            "canonical": "src_canon" in s.load("store/ingest/canonical"),
            "migrations": [v for v, _ in s.migrations()],
        }))
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PYTHONPATH"] = str(target)
    run = subprocess.run([sys.executable, "-c", probe], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(got["pipeline"]).resolve().is_relative_to(target.resolve())
    assert Path(got["root"]).resolve().is_relative_to(target.resolve())
    assert got["init"] and got["canonical"]
    assert got["migrations"] == [v for v, _ in sqlfiles.migrations()]


def _tree_packages() -> set[str]:
    """Dotted names of every folder of pipeline/ and of sql/ (shipped as pipeline.sql.*)."""
    def folders(root: Path, prefix: str) -> set[str]:
        return {".".join((prefix, *d.relative_to(root).parts)) for d in [root, *root.rglob("*")]
                if d.is_dir() and d.name != "__pycache__"}
    return folders(REPO / "pipeline", "pipeline") | folders(REPO / "sql", "pipeline.sql")


def test_pyproject_packages_list_the_tree():
    """[tool.setuptools] packages names every folder of the tree, and nothing else (no wheel warnings)."""
    import tomllib
    config = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    listed = config["packages"]
    assert len(listed) == len(set(listed))
    tree = _tree_packages()
    assert {"pipeline", "pipeline.estimate", "pipeline.sql", "pipeline.sql.store.schema"} <= tree
    assert sorted(tree - set(listed)) == []          # a folder the list lacks
    assert sorted(set(listed) - tree) == []          # a listed package that does not exist
    assert config["package-dir"] == {"pipeline.sql": "sql"}
    # Code folders are regular packages; SQL folders are data only.
    for name in tree:
        folder = REPO / "sql" / Path(*name.split(".")[2:]) if name.startswith("pipeline.sql") \
            else REPO / Path(*name.split("."))
        assert (folder / "__init__.py").is_file() != name.startswith("pipeline.sql"), name


# What `radalign --help`, `sql`, `ingest`, `history`, `export` and `run` import before any work.
START_UP = [("cli", ["pipeline.cli"]),
            ("sql", ["pipeline.store.query"]),
            ("ingest", ["pipeline.store.ingest", "pipeline.store.sites", "pipeline.asterix"]),
            ("history/export", ["pipeline.jobs.history", "pipeline.jobs.export"]),
            ("run", ["pipeline.jobs.workflow", "pipeline.progress", "pipeline.results"])]
HEAVY = ["scipy.stats", "matplotlib", "duckdb"]


def test_start_up_does_not_import_scipy_stats_or_matplotlib(tmp_path):
    """scipy.stats (~1 s) and matplotlib are imported only where used (the report's figures),
    DuckDB (~0.6 s) not before a command that opens the store."""
    probe = textwrap.dedent(f"""
        import importlib, json, sys
        found = {{}}
        for command, modules in {START_UP!r}:
            for m in modules:
                importlib.import_module(m)
            found[command] = [h for h in {HEAVY!r} if h in sys.modules]
        importlib.import_module("pipeline.report.figures")
        found["report"] = [h for h in {HEAVY!r} if h in sys.modules]
        print(json.dumps(found))
    """)
    run = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    found = json.loads(run.stdout.strip().splitlines()[-1])
    assert found == {"cli": [], "sql": ["duckdb"], "ingest": ["duckdb"], "history/export": ["duckdb"],
                     "run": ["duckdb"], "report": ["matplotlib", "duckdb"]}


def test_alignment_pair_rows_written_before_schema_10_read_back_unchanged(tmp_path):
    """Migration 10 keeps the stored pairs of earlier runs as written (whatever fragment_radar says)."""
    path = tmp_path / "v9.duckdb"
    con = duckdb.connect(str(path))
    for version, sql in sqlfiles.migrations():
        if version < 10:
            con.execute(sql)
            con.execute("INSERT INTO schema_version VALUES (?, now())", [version])
    rows = [(3, 7, "R1", "R2", 1.5, 0.25, 40, 41, 0.6, -0.8, 1e5, 12.5, 9e3, 2e5, 200.25, 9.1e3, -0.5),
            (3, 2, "R2", "R3", -2.0, None, 10, 11, 1.0, 0.0, None, None, None, 3e4, 1.0, 2.0, 0.125)]
    con.executemany("INSERT INTO alignment_pair VALUES (" + ", ".join("?" * 17) + ")", rows)
    con.close()
    con = store.connect(path)
    try:
        assert con.execute("SELECT * FROM alignment_pair").fetchall() == sorted(rows, key=lambda r: r[:4])
        assert con.execute("SELECT count(*) FROM alignment_pair_data").fetchall() == [(0,)]
    finally:
        con.close()
