"""End-to-end `radalign run` benchmark on a simulated 24-hour, 12-radar day.

Prints the run's wall time, plots/s (all iterations and clock offsets
included) and its peak RSS (measured in a child process that does only the
run).  Targets: >= 300k plots/s on 2 cores, peak RSS <= 3 GB.
Usage: python benchmarks/bench_run.py [--hours 24]
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def child(db: str) -> None:
    import resource
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    t = time.perf_counter()
    res = run_mod.run(db, RunSettings())
    wall = time.perf_counter() - t
    print(json.dumps({"wall_s": wall, "plots": res.n_plots, "iterations": len(res.output.iterations),
                      "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))


def main() -> None:
    from _data import CACHE, peak_rss_mb_of, simulated_db
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--child", default=None)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    src = simulated_db(args.hours)
    db = CACHE / f"run-{args.hours:g}h.duckdb"
    shutil.copy(src, db)          # a fresh copy: each benchmark starts with no runs
    import duckdb
    con = duckdb.connect(str(db), read_only=True)
    stored = con.sql("SELECT count(*) FROM plots").fetchall()[0][0]
    con.close()
    rss, out = peak_rss_mb_of(__file__, "--child", str(db))
    r = json.loads(out.strip().splitlines()[-1])
    print(f"radalign run on {args.hours:g} h, 12 radars: {stored:,} plots stored, {r['plots']:,} in fragments; "
          f"{r['iterations']} iterations; {r['wall_s']:.1f} s = {stored / r['wall_s'] / 1e3:.0f}k plots/s "
          f"(stored plots); peak RSS {max(rss, r['rss_mb']):.0f} MB")


if __name__ == "__main__":
    main()
