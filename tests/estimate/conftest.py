"""Fixtures shared by the solve's tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def solve_store(tmp_path_factory):
    """A store of a seeded simulation of pipeline.sim (8 radars, 0.5 h), ingested, never run."""
    from pipeline import sim
    from pipeline.store import ingest
    folder = tmp_path_factory.mktemp("solve")
    sim.simulate(folder, seed=5, n_radars=8, hours=0.5)
    db = folder / "s.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    return db
