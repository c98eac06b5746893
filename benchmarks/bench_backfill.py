"""Backfill benchmark: days of a simulated archive on a local Dask cluster, 1 and 2 workers.

Prints, side by side: the plain compute of each day in this process, one
after the other (what a worker does: ingest the day's files into a
temporary DuckDB file, calibrate), and the wall time of `backfill` with a
LocalCluster of 1 and of 2 worker processes (cluster start and stop, shipping
the tables, the client's writes included).  The cluster's overhead per day
is (backfill wall - sum of plain compute) / days.  Each day's wall and CPU
seconds and its steps (imports, ingest, calibrate, tables) on the worker,
against the same day's in this process, tell a slower worker (more CPU for
the same work) from a waiting one (same CPU, more wall).

Usage: python benchmarks/bench_backfill.py [--days 3] [--hours 1] [--radars 12]
Data is cached in $RADALIGN_BENCH_CACHE (default /tmp/radalign-bench).
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FIRST_DAY = dt.date(2026, 1, 15)


def main() -> None:
    from _data import CACHE, daily_archive
    from pipeline.jobs import backfill as bf
    from pipeline.jobs.backfill_archive import files_by_day
    from pipeline.jobs.backfill_day import compute_day
    from pipeline.settings import RunSettings
    from pipeline.store.sites import read_sites

    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--hours", type=float, default=1.0, help="hours of traffic per day")
    ap.add_argument("--radars", type=int, default=12)
    args = ap.parse_args()
    root = daily_archive("backfill", FIRST_DAY, args.days, args.hours, args.radars)
    pattern = str(root / "date=*" / "*.parquet")
    days = [FIRST_DAY + dt.timedelta(days=k) for k in range(args.days)]
    files = files_by_day(pattern)
    sites = read_sites(root / "sites.csv")

    plain, plain_cpu = [], []
    for day in days:
        t = time.perf_counter()
        res = compute_day([str(p) for p in files[day]], sites, bf.day_settings(RunSettings(), day))
        plain.append(time.perf_counter() - t)
        plain_cpu.append(res["cpu_s"])
        assert res["status"] == "success", res["message"]
        print(f"  plain {day}: {res['stats']['n_plots']:,} plots in fragments, {plain[-1]:.1f} s, "
              f"{res['cpu_s']:.1f} CPU s ({_phases(res['phases_s'])})", flush=True)
    total_plain = sum(plain)

    walls, cpu = {}, {}
    for n in (1, 2):
        db = CACHE / f"backfill-bench-{n}w-{os.getpid()}.duckdb"
        db.unlink(missing_ok=True)
        t = time.perf_counter()
        summary = bf.backfill(db, days[0], days[-1] + dt.timedelta(days=1), pattern, root / "sites.csv",
                              n_workers=n)
        walls[n] = time.perf_counter() - t
        assert summary.ok, [d.message for d in summary.failed]
        per_day = ", ".join(f"{d.compute_s:.1f} s / {d.cpu_s:.1f} CPU s ({_phases(d.phases_s)})"
                            for d in summary.days)
        print(f"  backfill, {n} worker{'s' * (n > 1)}: {walls[n]:.1f} s wall; the days on the workers: {per_day} "
              f"(the first task of a worker process includes its imports)", flush=True)
        cpu[n] = sum(d.cpu_s for d in summary.days)
        db.unlink()

    print(f"\n{args.days} days x {args.hours:g} h, {args.radars} radars; {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'':28}{'wall s':>8}{'per day s':>11}{'overhead/day s':>16}{'speed-up':>10}{'day CPU s':>11}")
    print(f"{'plain, one day after another':28}{total_plain:>8.1f}{total_plain / args.days:>11.1f}"
          f"{'-':>16}{1.0:>10.2f}{sum(plain_cpu) / args.days:>11.2f}")
    for n, w in walls.items():
        print(f"{f'backfill, {n} worker(s)':28}{w:>8.1f}{w / args.days:>11.1f}"
              f"{(w - total_plain) / args.days:>16.1f}{total_plain / w:>10.2f}{cpu[n] / args.days:>11.2f}")
    print("day CPU s: the task's own process CPU seconds (on a worker: its worker process's, all threads)")


def _phases(phases: dict) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in phases.items())


if __name__ == "__main__":
    main()
