"""Benchmark data: simulated plot databases, made once and cached outside the repo."""
from __future__ import annotations

import os
import time
from pathlib import Path

CACHE = Path(os.environ.get("RADALIGN_BENCH_CACHE", "/tmp/radalign-bench"))


def simulated_db(hours: float, seed: int = 7) -> Path:
    """A database holding ``hours`` of the default 12-radar scenario (simulated, ingested)."""
    from pipeline.store import ingest
    from pipeline import sim as simulate
    folder = CACHE / f"sim-{hours:g}h-seed{seed}"
    db = folder / "radalign.duckdb"
    if db.exists():
        return db
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    simulate.simulate(folder, seed=seed, hours=hours)
    print(f"  (simulated {hours:g} h in {time.perf_counter() - t:.1f} s)", flush=True)
    tmp = folder / "building.duckdb"
    if tmp.exists():
        tmp.unlink()
    ingest.ingest(tmp, [str(folder / "plots.parquet")], folder / "sites.csv")
    tmp.rename(db)
    return db


def peak_rss_mb_of(fn_path: str, *args: str) -> tuple[float, str]:
    """Run ``python fn_path args`` in a child; (its peak RSS in MB, its stdout)."""
    import resource
    import subprocess
    import sys
    out = subprocess.run([sys.executable, fn_path, *args], check=True, capture_output=True, text=True)
    rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return rss_kb / 1024.0, out.stdout
