"""Alignment-stage benchmark (issue: SQL fragments + PCA on Arrow/numpy batches).

Prints, measured side by side in one run on the same database (best of three
runs each, alternating):
  * the floor: one plain DuckDB pass computing per (aircraft, window, radar)
    the count, averages and covariance of the plots;
  * the whole stage: stored plots -> fragment groups (SQL) -> corrected ECEF,
    ENU, PCA, gate, cross-track offsets (numpy);
  * the ratio stage / floor, plots/s, peak RSS, and the 10M / 1M time ratio.
Usage: python benchmarks/bench_alignment.py [--hours-big 24] [--hours-small 2.4]
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FLOOR_SQL = """
SELECT aircraft_id, CAST(floor(epoch_us(time) / 150000000) AS BIGINT) AS win, radar_id,
       count(*), avg(lat_deg), avg(lon_deg), avg(altitude_m),
       var_pop(lat_deg), var_pop(lon_deg), covar_pop(lat_deg, lon_deg)
FROM plots GROUP BY ALL
"""


def measure(db: Path) -> dict:
    import numpy as np
    from pipeline.estimate import align
    from pipeline.store import db as store
    from pipeline.estimate.model import Biases, Network
    from pipeline.settings import RunSettings
    from pipeline.store.sites import load_sites
    con = store.connect(db, read_only=True)
    n = con.sql("SELECT count(*) FROM plots").fetchall()[0][0]
    con.sql(FLOOR_SQL).fetchall()          # warm the buffer pool for both
    floor_s = stage_s = t_groups = float("inf")
    net = Network(load_sites(con))
    settings = RunSettings()
    # Biases of a few degrees, as in a first iteration: the correction is not free.
    rng = np.random.default_rng(0)
    b = Biases(rng.uniform(-5, 5, len(net)), rng.uniform(-1000, 1000, len(net)), np.zeros(len(net)))
    # Best of three each, alternating, so both see the same machine.
    for _ in range(3):
        t = time.perf_counter()
        con.sql(FLOOR_SQL).fetchall()
        floor_s = min(floor_s, time.perf_counter() - t)
        t = time.perf_counter()
        align.form_groups(con, settings)
        t_groups = min(t_groups, time.perf_counter() - t)
        al = align.align(con, net, b, settings)
        stage_s = min(stage_s, time.perf_counter() - t)
    con.close()
    return {"plots": n, "floor_s": floor_s, "stage_s": stage_s, "groups_s": t_groups,
            "fragments": al.n_fragments, "used": int(al.f_used.sum())}


def main() -> None:
    from _data import simulated_db
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours-big", type=float, default=24.0)
    ap.add_argument("--hours-small", type=float, default=2.4)
    args = ap.parse_args()
    small = simulated_db(args.hours_small)
    big = simulated_db(args.hours_big)
    rs = measure(small)
    rb = measure(big)
    for name, r in (("small", rs), ("big", rb)):
        print(f"{name}: {r['plots']:,} plots; floor pass {r['floor_s']:.2f} s; stage {r['stage_s']:.2f} s "
              f"(SQL fragments {r['groups_s']:.2f} s) = {r['plots'] / r['stage_s'] / 1e6:.2f} M plots/s; "
              f"stage/floor = {r['stage_s'] / r['floor_s']:.2f}; {r['fragments']:,} fragments, {r['used']:,} used")
    print(f"linearity: time(big)/time(small) = {rb['stage_s'] / rs['stage_s']:.2f} "
          f"for {rb['plots'] / rs['plots']:.1f}x the plots")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
