"""`radalign sql "SELECT * FROM plots"` on a large store: rows/s and peak RSS per output format.

    .venv/bin/python benchmarks/bench_sql.py [--rows 5000000] [--formats csv,json,table]

The store is synthesised (plots rows straight into the schema, no simulation:
the output path is measured, not the geometry) and cached under
$RADALIGN_BENCH_CACHE (default /tmp/radalign-bench).  Each format runs the
real CLI in a child process with stdout to /dev/null; the child's own peak RSS
comes from wait4.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._data import CACHE  # noqa: E402

RADALIGN = str(Path(sys.executable).with_name("radalign"))

SYNTH = """
INSERT INTO plots
SELECT 'R' || lpad(CAST(i % 12 + 1 AS VARCHAR), 2, '0')              AS radar_id,
       printf('%06X', (i // 400) % 16777216)                          AS aircraft_id,
       TIMESTAMP '2026-01-15 00:00:00' + to_microseconds(i * 8)       AS time,
       20000 + (i * 7919) % 250000 + 0.25                             AS range_m,
       ((i * 104729) % 3600000) / 10000.0                             AS azimuth_deg,
       3000 + (i % 9000)                                              AS altitude_m,
       50 + ((i * 31) % 800000) / 100000.0                            AS lat_deg,
       5 + ((i * 17) % 900000) / 100000.0                             AS lon_deg,
       true AS associable, NULL AS mode_3a, NULL AS track_number, NULL AS report_type, 1 AS file_id
FROM range(?) AS t(i)
"""


def store(rows: int) -> Path:
    from pipeline.store.db import connect
    db = CACHE / f"sql-{rows}.duckdb"
    if db.exists():
        return db
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = db.with_suffix(".building")
    tmp.unlink(missing_ok=True)
    t = time.perf_counter()
    con = connect(tmp)
    con.execute(SYNTH, [rows])
    con.close()
    tmp.rename(db)
    print(f"  (synthesised {rows:,} plots in {time.perf_counter() - t:.1f} s: {db})", flush=True)
    return db


def measure(db: Path, fmt: str) -> tuple[float, float, float, int]:
    """(wall seconds, CPU seconds, child peak RSS in MiB, bytes written) of one `radalign sql` run."""
    out_path = CACHE / f"sql-out.{fmt}"
    with open(out_path, "wb") as out:
        t = time.perf_counter()
        proc = subprocess.Popen([RADALIGN, "sql", "--db", str(db), "SELECT * FROM plots", "--format", fmt],
                                stdout=out, stderr=subprocess.PIPE)
        _, status, usage = os.wait4(proc.pid, 0)
        took = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"radalign sql --format {fmt} failed: {proc.stderr.read().decode()}")
    size = out_path.stat().st_size
    out_path.unlink()
    return took, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=5_000_000)
    ap.add_argument("--formats", default="csv,json,table")
    args = ap.parse_args()
    db = store(args.rows)
    print(f"radalign sql 'SELECT * FROM plots' on {args.rows:,} plots ({db.stat().st_size / 2**20:.0f} MiB store)")
    # CPU seconds as well as wall time: on a shared machine the wall time says more about the neighbours.
    print(f"{'format':<6}  {'wall s':>7}  {'rows/s':>10}  {'CPU s':>7}  {'rows/CPU-s':>10}  "
          f"{'peak RSS MiB':>12}  {'output MiB':>10}")
    for fmt in args.formats.split(","):
        took, cpu, rss, size = measure(db, fmt)
        print(f"{fmt:<6}  {took:7.1f}  {args.rows / took:10,.0f}  {cpu:7.1f}  {args.rows / cpu:10,.0f}  "
              f"{rss:12.0f}  {size / 2**20:10.0f}", flush=True)


if __name__ == "__main__":
    main()
