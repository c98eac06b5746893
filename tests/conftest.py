"""Shared test helpers: small synthetic scenes and simulated databases."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
RADALIGN = str(Path(sys.executable).with_name("radalign"))


def cli(*args, cwd=None, timeout=120):
    """Run the installed `radalign` console script; the CompletedProcess (text)."""
    return subprocess.run([RADALIGN, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


def query(db, sql, params=None):
    """Rows of a query on a read-only connection to ``db``."""
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql, params or []).fetchall()
    finally:
        con.close()


def write_inputs(folder: Path, plots: pa.Table, sites: pa.Table, name: str = "plots.parquet"):
    """Write plots (Parquet) and sites (CSV) into ``folder``; return their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    pq.write_table(plots, folder / name)
    pacsv.write_csv(sites, folder / "sites.csv")
    return folder / name, folder / "sites.csv"


def ingest_tables(db: Path, plots: pa.Table, sites: pa.Table, folder: Path):
    from pipeline.store import ingest
    p, s = write_inputs(folder, plots, sites)
    return ingest.ingest(db, [str(p)], s)


@pytest.fixture(scope="session")
def shared_dir():
    if not SHARED.is_dir():
        pytest.skip("../shared is not present beside the project")
    return SHARED


def simulated_store(folder: Path, sim: dict, name: str = "radalign.duckdb") -> Path:
    """Simulate ``sim`` (ScenarioConfig keywords) into ``folder / "sim"`` and ingest it into ``folder / name``."""
    from pipeline import sim as simulate
    from pipeline.store import ingest
    simulate.simulate(folder / "sim", **sim)
    db = folder / name
    ingest.ingest(db, [str(folder / "sim" / "plots.parquet")], folder / "sim" / "sites.csv")
    return db


def simulated_run_store(folder: Path, sim: dict, settings=None, name: str = "radalign.duckdb") -> Path:
    """Simulate ``sim`` (ScenarioConfig keywords) into ``folder``, ingest it and run once (must succeed)."""
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    db = simulated_store(folder, sim, name)
    assert run_mod.run(db, settings or RunSettings()).status == "success"
    return db
