"""Benchmark data: simulated plot databases, made once and cached outside the repo."""
from __future__ import annotations

import os
import time
from pathlib import Path

CACHE = Path(os.environ.get("RADALIGN_BENCH_CACHE", "/tmp/radalign-bench"))


def fresh_copy(src: Path, dst: Path) -> Path:
    """Copy the store ``src`` to ``dst`` and flush the copy to disk before anything is timed.

    A just-copied file is hundreds of MB of dirty pages: the first COMMIT of a
    run on it (its fsync) would pay their writeback (24 h: 0.3-0.4 s), a cost
    of the benchmark's copy that a store written long ago does not have.
    """
    import shutil
    shutil.copyfile(src, dst)
    fd = os.open(dst, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return dst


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


def calibrated_world(folder: Path, seed: int, hours: float, radars: int, aircraft: int, realistic: bool,
                     known: bool):
    """(truth, store path, settings, run output) of one simulated world, ingested and run once.

    ``known``: run with the world's measurement model (``measurement.known_from_truth``), else
    with ``RunSettings()`` as shipped.
    """
    import json
    from pipeline import run as run_mod
    from pipeline import sim
    from pipeline.estimate import measurement
    from pipeline.settings import RunSettings
    from pipeline.store import ingest
    sim.simulate(folder, seed=seed, hours=hours, n_radars=radars, n_aircraft_concurrent=aircraft,
                 realistic=realistic)
    truth = json.loads((folder / "truth.json").read_text())
    db = folder / "db.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    settings = measurement.known_from_truth(truth) if known else RunSettings()
    return truth, db, settings, run_mod.run(db, settings).output


def daily_archive(name: str, first_day, n_days: int, hours: float, radars: int, seed: int = 7) -> Path:
    """A cached date=YYYY-MM-DD archive of ``n_days`` simulated days (backfill and pooled runs)."""
    from pipeline.jobs.backfill_archive import write_daily_archive
    root = CACHE / f"{name}-{radars}r-{n_days}d-{hours:g}h"
    if not (root / "sites.csv").exists():
        t = time.perf_counter()
        write_daily_archive(root, first_day, n_days, hours_per_day=hours, n_radars=radars, seed=seed)
        print(f"  (simulated {n_days} days in {time.perf_counter() - t:.0f} s)", flush=True)
    return root


def peak_rss_mb_of(fn_path: str, *args: str) -> tuple[float, str]:
    """Run ``python fn_path args`` in a child; (its peak RSS in MB, its stdout)."""
    import resource
    import subprocess
    import sys
    out = subprocess.run([sys.executable, fn_path, *args], check=True, capture_output=True, text=True)
    rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return rss_kb / 1024.0, out.stdout
