"""Pooled multi-day run benchmark: 1, 2 and 4 days, and 1 against 2 workers.

Prints, side by side, for a pooled run (``radalign run --pool-days``) on a
LocalCluster of worker processes: wall seconds and CPU seconds (this process
and its worker processes), per day and relative to one day, for 1, 2 and 4
days with 1 worker (and the CPU seconds each added day costs, the fixed
cost of a pooled run apart); then 4 days with 1 and with 2 workers; and the
one-process run on the same plots (every day ingested into one store, then
``radalign run --from D1 --to D2``), with the largest bias difference between
the two.  Wall time is noisy on a shared machine: read the CPU columns for
linearity, the wall columns for the workers' speed-up.

Usage: python benchmarks/bench_pool.py [--hours 1] [--radars 12]
Data is cached in $RADALIGN_BENCH_CACHE (default /tmp/radalign-bench).
"""
from __future__ import annotations

import argparse
import datetime as dt
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FIRST_DAY = dt.date(2026, 1, 15)
MAX_DAYS = 4


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (the worker processes)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _measured(fn):
    t, c = time.perf_counter(), _cpu_s()
    out = fn()
    return out, time.perf_counter() - t, _cpu_s() - c


def _biases(db, run_id):
    import duckdb
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute("SELECT radar_id, azimuth_bias_deg, range_bias_m FROM radar_bias WHERE run_id = ? "
                           "ORDER BY radar_id", [run_id]).fetchall()
    finally:
        con.close()


def main() -> None:
    from _data import daily_archive

    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0, help="hours of traffic per day")
    ap.add_argument("--radars", type=int, default=12)
    args = ap.parse_args()
    root = daily_archive("pool", FIRST_DAY, MAX_DAYS, args.hours, args.radars)
    with tempfile.TemporaryDirectory(prefix="radalign-bench-pool-") as folder:
        _measure(root, Path(folder), args)


def _measure(root: Path, tmp: Path, args) -> None:
    """Run and print the figures; the stores go to ``tmp``."""
    from pipeline import run as run_mod
    from pipeline.jobs import pool
    from pipeline.settings import RunSettings
    from pipeline.store import ingest

    pattern = str(root / "date=*" / "*.parquet")

    def pooled(n_days, n_workers):
        db = tmp / f"pool-{n_days}d-{n_workers}w.duckdb"
        end = FIRST_DAY + dt.timedelta(days=n_days)
        run_id, wall, cpu = _measured(lambda: pool.pooled_run(db, FIRST_DAY, end, pattern, root / "sites.csv",
                                                              n_workers=n_workers))
        print(f"  pooled {n_days} day(s), {n_workers} worker(s): {wall:.1f} s wall, {cpu:.1f} CPU s", flush=True)
        return db, run_id, wall, cpu

    runs = {(n, 1): pooled(n, 1) for n in (1, 2, MAX_DAYS)}
    runs[(MAX_DAYS, 2)] = pooled(MAX_DAYS, 2)

    def one_process(n_days):
        db = tmp / f"one-{n_days}d.duckdb"
        end = FIRST_DAY + dt.timedelta(days=n_days)
        ingest.ingest(db, [str(root / f"date={FIRST_DAY + dt.timedelta(days=k)}" / "*.parquet")
                           for k in range(n_days)], root / "sites.csv")
        s = RunSettings(time_from=dt.datetime.combine(FIRST_DAY, dt.time()), time_to=dt.datetime.combine(end, dt.time()))
        return db, run_mod.run(db, s).run_id
    # In this process, its imports already made: compare CPU s per added day, not totals.
    one_1 = _measured(lambda: one_process(1))
    (one_db, one_id), one_wall, one_cpu = _measured(lambda: one_process(MAX_DAYS))

    print(f"\n{args.radars} radars, {args.hours:g} h a day")
    print(f"{'days':>5} {'workers':>8} {'wall s':>8} {'CPU s':>8} {'CPU s/day':>10} {'CPU vs 1 day x days':>20}")
    cpu_1 = runs[(1, 1)][3]
    for (n, w), (_, _, wall, cpu) in runs.items():
        print(f"{n:>5} {w:>8} {wall:>8.1f} {cpu:>8.1f} {cpu / n:>10.2f} {cpu / (cpu_1 * n):>20.2f}")
    print(f"{1:>5} {'one proc':>8} {one_1[1]:>8.1f} {one_1[2]:>8.1f} {one_1[2]:>10.2f} "
          f"{one_1[2] / cpu_1:>20.2f}   (ingest + radalign run, in this process)")
    print(f"{MAX_DAYS:>5} {'one proc':>8} {one_wall:>8.1f} {one_cpu:>8.1f} {one_cpu / MAX_DAYS:>10.2f} "
          f"{one_cpu / (cpu_1 * MAX_DAYS):>20.2f}   (ingest + radalign run, in this process)")
    print(f"one process: {(one_cpu - one_1[2]) / (MAX_DAYS - 1):.1f} CPU s per added day")
    # A pooled run has a fixed cost (cluster start, the worker's imports) and a cost per day:
    # linear in days means equal increments.
    c = {n: runs[(n, 1)][3] for n in (1, 2, MAX_DAYS)}
    print(f"\nCPU s per added day (1 worker): 1->2 days {c[2] - c[1]:.1f}, "
          f"2->{MAX_DAYS} days {(c[MAX_DAYS] - c[2]) / (MAX_DAYS - 2):.1f}; "
          f"fixed cost {2 * c[1] - c[2]:.1f} CPU s")
    w1, w2 = runs[(MAX_DAYS, 1)][2], runs[(MAX_DAYS, 2)][2]
    print(f"\n{MAX_DAYS} days: 2 workers / 1 worker wall = {w2 / w1:.2f}")
    got = _biases(*runs[(MAX_DAYS, 2)][:2])
    want = _biases(one_db, one_id)
    d_az = max(abs(g[1] - w[1]) for g, w in zip(got, want) if g[1] is not None and w[1] is not None)
    d_r = max(abs(g[2] - w[2]) for g, w in zip(got, want) if g[2] is not None and w[2] is not None)
    print(f"pooled vs one process ({MAX_DAYS} days): max |d azimuth| {d_az:.2e} deg, max |d range| {d_r:.2e} m")


if __name__ == "__main__":
    main()
