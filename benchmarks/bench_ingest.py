"""Benchmark of `pipeline.store.ingest.ingest` (a script, not a test).

Writes a plot archive of realistic valid plots (12 radars, ~2000 aircraft, one
day, both position forms) as Parquet, then ingests it into a fresh database in
a child process that does nothing else, and reports rows/s and that child's
peak RSS.  Then the same for a polar-only file, where ingest computes the
geographic form (the geometry path).

    python benchmarks/bench_ingest.py                 # 10M both-forms, 2M polar-only
    python benchmarks/bench_ingest.py --rows 1e6 --polar-rows 2e5 --keep DIR

Targets: >= 2M rows/s on 2 cores, and peak RSS < 2 GB, for the 10M-row file.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline import geodesy

N_RADARS = 12
N_AIRCRAFT = 2000
DAY0 = dt.datetime(2024, 3, 1)
TARGET_ROWS_S = 2e6
TARGET_RSS_B = 2 * 1024 ** 3


def make_sites(rng) -> list[tuple[str, float, float, float]]:
    """12 radars spread over ~1000 x 800 km of western Europe."""
    lat = rng.uniform(44.0, 52.0, N_RADARS)
    lon = rng.uniform(-2.0, 10.0, N_RADARS)
    h = rng.uniform(0.0, 1500.0, N_RADARS)
    return [(f"R{i + 1:02d}", float(lat[i]), float(lon[i]), float(h[i])) for i in range(N_RADARS)]


def write_sites(path: Path, sites) -> None:
    lines = ["radar_id,lat_deg,lon_deg,height_m"] + [f"{r},{la!r},{lo!r},{h!r}" for r, la, lo, h in sites]
    path.write_text("\n".join(lines) + "\n")


def write_plots(path: Path, n: int, sites, seed: int, *, geographic: bool, chunk: int = 1_000_000) -> None:
    """n valid plots sorted by time, written in row groups of `chunk` rows."""
    rng = np.random.default_rng(seed)
    site_lat = np.array([s[1] for s in sites])
    site_lon = np.array([s[2] for s in sites])
    site_h = np.array([s[3] for s in sites])
    radar_names = pa.array([s[0] for s in sites])
    aircraft_names = pa.array([f"{0x400000 + 37 * k:06X}" for k in range(N_AIRCRAFT)])   # Mode S-like
    frames = geodesy.SiteFrames(site_lat, site_lon, site_h)
    # Distinct, increasing microsecond time stamps over one day: no two plots share a key.
    step_us = (86_400 * 1_000_000) // n
    fields = [("radar_id", pa.string()), ("aircraft_id", pa.string()), ("time", pa.timestamp("us")),
              ("range_m", pa.float64()), ("azimuth_deg", pa.float64()), ("altitude_m", pa.float64())]
    if geographic:
        fields += [("lat_deg", pa.float64()), ("lon_deg", pa.float64())]
    schema = pa.schema(fields)
    t0_us = int((DAY0 - dt.datetime(1970, 1, 1)).total_seconds() * 1_000_000)
    with pq.ParquetWriter(path, schema) as writer:
        for start in range(0, n, chunk):
            m = min(chunk, n - start)
            radar = rng.integers(0, N_RADARS, m)
            aircraft = rng.integers(0, N_AIRCRAFT, m)
            t_us = t0_us + (start + np.arange(m, dtype=np.int64)) * step_us + rng.integers(0, step_us, m)
            rng_m = rng.uniform(5e3, 450e3, m)
            az = rng.uniform(0.0, 360.0, m)
            alt = rng.uniform(300.0, 13000.0, m)
            alt = np.where(np.abs(alt - site_h[radar]) < rng_m, alt, site_h[radar])
            cols = [pa.DictionaryArray.from_arrays(pa.array(radar, pa.int32()), radar_names).cast(pa.string()),
                    pa.DictionaryArray.from_arrays(pa.array(aircraft, pa.int32()), aircraft_names).cast(pa.string()),
                    pa.array(t_us, pa.int64()).cast(pa.timestamp("us")),
                    pa.array(rng_m), pa.array(az), pa.array(alt)]
            if geographic:
                x, y, z = frames.polar_to_ecef(radar, rng_m, az, alt)
                lat, lon, _ = geodesy.ecef_to_geodetic(x, y, z)
                cols += [pa.array(lat), pa.array(lon)]
            writer.write_table(pa.Table.from_arrays(cols, schema=schema))


def child(db: str, plots: str, sites: str) -> None:
    """Ingest only, then report (run in its own process: its peak RSS is the ingest's)."""
    from pipeline.store.ingest import ingest
    t = time.perf_counter()
    summary = ingest(db, [plots], sites)
    elapsed = time.perf_counter() - t
    usage = resource.getrusage(resource.RUSAGE_SELF)
    peak_kb = usage.ru_maxrss                                          # KiB on Linux
    print(json.dumps({"elapsed_s": elapsed, "rows_stored": summary.rows_stored,
                      "rows_rejected": summary.rows_rejected, "peak_rss_bytes": peak_kb * 1024,
                      "cpu_s": usage.ru_utime + usage.ru_stime}))


def run_child(db: Path, plots: Path, sites: Path) -> dict:
    done = subprocess.run([sys.executable, __file__, "--child", str(db), str(plots), str(sites)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        sys.stderr.write(done.stderr)
        raise SystemExit(f"ingest child failed ({done.returncode})")
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench(label: str, workdir: Path, n: int, sites, seed: int, geographic: bool) -> dict:
    plots = workdir / f"{label}.parquet"
    t = time.perf_counter()
    write_plots(plots, n, sites, seed, geographic=geographic)
    gen_s = time.perf_counter() - t
    db = workdir / f"{label}.duckdb"
    for p in (db, Path(str(db) + ".wal")):
        p.unlink(missing_ok=True)
    res = run_child(db, plots, workdir / "sites.csv")
    if res["rows_stored"] != n or res["rows_rejected"] != 0:
        raise SystemExit(f"{label}: expected {n} stored, 0 rejected; got {res}")
    res.update(label=label, rows=n, rows_per_s=n / res["elapsed_s"], generate_s=gen_s,
               file_mb=plots.stat().st_size / 1e6)
    print(f"{label:>12}: {n:>11,} rows in {res['elapsed_s']:7.2f} s = {res['rows_per_s'] / 1e6:6.2f} M rows/s, "
          f"peak RSS {res['peak_rss_bytes'] / 2 ** 30:5.2f} GiB, CPU {res['cpu_s']:6.1f} s  (file {res['file_mb']:.0f} MB, "
          f"generated in {gen_s:.1f} s)", flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=float, default=10e6, help="rows of the both-forms file (default 10M)")
    ap.add_argument("--polar-rows", type=float, default=2e6, help="rows of the polar-only file (default 2M)")
    ap.add_argument("--keep", type=Path, default=None, help="work in this folder and keep the files")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="also print the figures as JSON")
    ap.add_argument("--child", nargs=3, metavar=("DB", "PLOTS", "SITES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child)
        return
    workdir = args.keep or Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        rng = np.random.default_rng(args.seed)
        sites = make_sites(rng)
        write_sites(workdir / "sites.csv", sites)
        print(f"cpus: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}, workdir: {workdir}", flush=True)
        results = []
        if args.rows > 0:
            r = bench("both-forms", workdir, int(args.rows), sites, args.seed + 1, geographic=True)
            r["meets_target"] = r["rows_per_s"] >= TARGET_ROWS_S and r["peak_rss_bytes"] < TARGET_RSS_B
            print(f"{'':>12}  target >= {TARGET_ROWS_S / 1e6:.0f} M rows/s and < 2 GiB: "
                  f"{'met' if r['meets_target'] else 'MISSED'}")
            results.append(r)
        if args.polar_rows > 0:
            results.append(bench("polar-only", workdir, int(args.polar_rows), sites, args.seed + 2,
                                 geographic=False))
        if args.json:
            print(json.dumps(results, indent=2))
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
