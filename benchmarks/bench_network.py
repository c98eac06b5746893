"""National network benchmark: `radalign run` on 12, 25 and 50 simulated radars.

The zone grows with the network so that radar and traffic density stay those
of the default 12-radar, 1000 km case: zone_km = 1000 * sqrt(radars / 12)
(50 radars: 2041 km) and aircraft = 200 * (zone_km / 1000)^2.  For each size
it prints the plots, simulate/ingest/run wall times, the run's peak RSS
(measured in a child that does only the run; its wall time with and without
the process start), and how many radars that share fragments with another
radar came out estimable, with the worst bias errors against the truth.
Cost vs radars: CPU microseconds per plot, and that against the first size
(x12; flat means the cost is linear in plots whatever the number of radars).
Targets (issue 14): 50 radars, 24 h: <= 3 min, <= 4 GB on 2 cores.

Usage: python benchmarks/bench_network.py [--hours 2] [--radars 12,25,50]
       [--profile 50]   (cProfile of that size's run, top 25 by cumulative time)
Data is cached in $RADALIGN_BENCH_CACHE (default /tmp/radalign-bench).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def child(db: str, profile_out: str | None) -> None:
    import resource
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    t = time.perf_counter()
    if profile_out:
        import cProfile
        import pstats
        prof = cProfile.Profile()
        res = prof.runcall(run_mod.run, db, RunSettings())
        wall = time.perf_counter() - t
        with open(profile_out, "w") as fh:
            pstats.Stats(prof, stream=fh).sort_stats("cumulative").print_stats(25)
            pstats.Stats(prof, stream=fh).sort_stats("tottime").print_stats(20)
    else:
        res = run_mod.run(db, RunSettings())
        wall = time.perf_counter() - t
    use = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"wall_s": wall, "run_id": res.run_id, "iterations": len(res.output.iterations),
                      "rss_mb": use.ru_maxrss / 1024, "cpu_s": use.ru_utime + use.ru_stime}))


def network_db(n_radars: int, hours: float, seed: int = 7) -> tuple[Path, dict]:
    """A store of the scaled scenario (cached), and the seconds simulate and ingest took."""
    from _data import CACHE
    folder = CACHE / f"net-{n_radars}r-{hours:g}h-seed{seed}"
    db = folder / "radalign.duckdb"
    times_file = folder / "times.json"
    if db.exists() and times_file.exists():
        return db, json.loads(times_file.read_text())
    from pipeline import sim
    from pipeline.store import ingest
    zone_km = 1000.0 * math.sqrt(n_radars / 12.0)
    aircraft = round(200 * (zone_km / 1000.0) ** 2)
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    sim.simulate(folder, seed=seed, n_radars=n_radars, hours=hours, zone_km=zone_km,
                 n_aircraft_concurrent=aircraft)
    times = {"simulate_s": time.perf_counter() - t, "zone_km": zone_km, "aircraft": aircraft}
    tmp = folder / "building.duckdb"
    tmp.unlink(missing_ok=True)
    t = time.perf_counter()
    ingest.ingest(tmp, [str(folder / "plots.parquet")], folder / "sites.csv")
    times["ingest_s"] = time.perf_counter() - t
    tmp.rename(db)
    times_file.write_text(json.dumps(times))
    return db, times


def outcome(db: Path, run_id: int, truth_path: Path) -> dict:
    """Radars with overlap (in a fragment with another radar), how many estimable, worst errors."""
    import duckdb
    truth = {r["radar_id"]: r for r in json.loads(truth_path.read_text())["radars"]}
    con = duckdb.connect(str(db), read_only=True)
    try:
        plots = con.sql("SELECT count(*) FROM plots").fetchall()[0][0]
        overlap = {r[0] for r in con.execute(
            "SELECT DISTINCT radar_id FROM fragment_radar WHERE run_id = ?", [run_id]).fetchall()}
        rows = con.execute("SELECT radar_id, estimable, azimuth_bias_deg, range_bias_m, reason "
                           "FROM radar_bias WHERE run_id = ?", [run_id]).fetchall()
    finally:
        con.close()
    est = [r for r in rows if r[1]]
    return {"plots": plots, "radars": len(rows), "overlap": len(overlap),
            "estimable": sum(1 for r in est if r[0] in overlap),
            "not_estimable": sorted(f"{r[0]}: {r[4]}" for r in rows if not r[1] and r[0] in overlap),
            "max_az_err_deg": max((abs(r[2] - truth[r[0]]["azimuth_bias_deg"]) for r in est), default=math.nan),
            "max_range_err_m": max((abs(r[3] - truth[r[0]]["range_bias_m"]) for r in est), default=math.nan)}


def main() -> None:
    from _data import CACHE, fresh_copy, peak_rss_mb_of
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=2.0)
    ap.add_argument("--radars", default="12,25,50")
    ap.add_argument("--profile", type=int, default=None, help="profile the run of this many radars")
    ap.add_argument("--child", default=None)
    ap.add_argument("--profile-out", default=None)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.profile_out)
        return
    print(f"radalign run on scaled networks, {args.hours:g} h of traffic (times in s, RSS in MB); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'radars':>6} {'zone_km':>7} {'aircraft':>8} {'plots':>11} {'sim':>6} {'ingest':>6} {'run':>6} "
          f"{'+start':>6} {'cpu':>6} {'kplots/s':>8} {'us/plot':>7} {'x12':>5} {'RSS':>6}  estimable/overlap  "
          f"max |err| az deg, range m")
    first_us = None
    for n in (int(x) for x in args.radars.split(",")):
        src, times = network_db(n, args.hours)
        db = CACHE / f"net-run-{n}r-{args.hours:g}h-{os.getpid()}.duckdb"
        fresh_copy(src, db)          # a fresh copy: each run starts with no runs
        prof = str(CACHE / f"profile-{n}r-{args.hours:g}h.txt") if args.profile == n else None
        t = time.perf_counter()
        rss, out = peak_rss_mb_of(__file__, "--child", str(db), *(["--profile-out", prof] if prof else []))
        proc_s = time.perf_counter() - t
        r = json.loads(out.strip().splitlines()[-1])
        o = outcome(db, r["run_id"], src.parent / "truth.json")
        # Cost per plot (CPU) against the first size: flat means linear in plots.
        us_plot = r["cpu_s"] / o["plots"] * 1e6
        first_us = first_us or us_plot
        print(f"{n:>6} {times['zone_km']:>7.0f} {times['aircraft']:>8} {o['plots']:>11,} {times['simulate_s']:>6.0f} "
              f"{times['ingest_s']:>6.1f} {r['wall_s']:>6.1f} {proc_s:>6.1f} {r['cpu_s']:>6.1f} {o['plots'] / proc_s / 1e3:>8.0f} {us_plot:>7.2f} {us_plot / first_us:>5.2f} "
              f"{max(rss, r['rss_mb']):>6.0f}  {o['estimable']:>3}/{o['overlap']:<3} of {o['radars']:<3}"
              f"        {o['max_az_err_deg']:.4f}, {o['max_range_err_m']:.1f}  (load {os.getloadavg()[0]:.1f})",
              flush=True)
        for line in o["not_estimable"]:
            print(f"         not estimable: {line}")
        if prof:
            print(f"         profile: {prof}")
        db.unlink()


if __name__ == "__main__":
    main()
