"""`--reference adsb` against the truth (issue 11 targets) on a simulated world.

Simulates (seeded, cached) the realistic world (`radalign simulate --realistic
--adsb 0.75`, 12 radars, 1 h by default), ingests plots and ADS-B, and runs:

  network        --reference network, settings' defaults (clock offsets mean-zero: compared after
                 removing the truth's mean, as the gauge says)
  adsb           --reference adsb, settings' defaults
  adsb+known     --reference adsb, the world's uniform atmosphere and refraction as known settings
                 (measurement.known_from_truth) instead of the ADS-B-fitted height model
                 (adsb_height_model = false): separates the height model's share of the error

For each it prints RMS errors over the estimable radars: clock offsets
(absolute, compared as they are, for the adsb rows), azimuth (deg), range (m),
the RMS of error/sigma of all three, and the run's CPU seconds; then the
ADS-B anchors alone (before fusion with the network).
Targets: clock <= 10 ms RMS, azimuth <= 0.0012 deg, range <= 3 m, error/sigma RMS <= 1.5.

Usage: python benchmarks/bench_reference.py [--radars 12] [--hours 1] [--seed 1] [--adsb 0.75]
Data is cached in $RADALIGN_BENCH_CACHE (default /tmp/radalign-bench).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import run as run_mod                      # noqa: E402
from pipeline import sim                                 # noqa: E402
from pipeline.estimate import measurement, reference     # noqa: E402
from pipeline.settings import RunSettings                # noqa: E402
from pipeline.store import adsb as adsb_store, ingest    # noqa: E402
from pipeline.store.db import connect                    # noqa: E402


def world(args) -> Path:
    root = Path(os.environ.get("RADALIGN_BENCH_CACHE", "/tmp/radalign-bench"))
    d = root / f"reference-r{args.radars}-h{args.hours:g}-s{args.seed}-a{args.adsb:g}"
    if not (d / "store.duckdb").exists():
        d.mkdir(parents=True, exist_ok=True)
        sim.simulate(d, adsb_fraction=args.adsb, seed=args.seed, n_radars=args.radars, hours=args.hours,
                     realistic=True, atmosphere=sim.atmosphere_of(True))
        ingest.ingest(d / "store.duckdb", [str(d / "plots.parquet")], sites_path=d / "sites.csv")
        adsb_store.ingest_adsb(d / "store.duckdb", [str(d / "adsb.parquet")])
    return d


def errors(out, truth: dict, absolute: bool) -> dict:
    radars = {r["radar_id"]: r for r in truth["radars"]}
    ids, inc, tm, b = out.network.radar_ids, out.increment, out.timing, out.biases
    true_dt = np.array([radars[r]["time_offset_s"] for r in ids])
    if not absolute and tm.estimable.any():
        true_dt = true_dt - true_dt[tm.estimable].mean()
    est = inc.estimable
    e_az = (b.azimuth_deg - [radars[r]["azimuth_bias_deg"] for r in ids])[est]
    e_r = (b.range_m - [radars[r]["range_bias_m"] for r in ids])[est]
    e_t = (tm.offset_s - true_dt)[tm.estimable]
    s_az = np.array([inc.sigma(i, 0) for i in range(len(ids))])[est]
    s_r = np.array([inc.sigma(i, 1) for i in range(len(ids))])[est]
    z = np.concatenate([e_az / s_az, e_r / s_r, e_t / tm.sigma_s[tm.estimable]])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")
    return {"clock_s": rms(e_t), "azimuth_deg": rms(e_az), "range_m": rms(e_r), "z": rms(z),
            "n": int(est.sum()), "gauge": tm.time_reference}


def anchor_errors(d: Path, settings: RunSettings, truth: dict) -> dict:
    con = connect(d / "store.duckdb", read_only=True)
    try:
        net = run_mod.measured_network(con, settings)
        t = time.process_time()
        anchors, _ = reference.adsb_anchors(con, net, settings)
        cpu = time.process_time() - t
    finally:
        con.close()
    radars = {r["radar_id"]: r for r in truth["radars"]}
    e_az, e_r, e_t, z = [], [], [], []
    for b, c in zip(anchors.bias, anchors.clock):
        t_ = radars[net.radar_ids[b.radar]]
        e = (b.mean[0] - t_["azimuth_bias_deg"], b.mean[1] - t_["range_bias_m"], c.offset_s - t_["time_offset_s"])
        e_az.append(e[0]); e_r.append(e[1]); e_t.append(e[2])
        z += [e[0] / np.sqrt(b.cov[0, 0]), e[1] / np.sqrt(b.cov[1, 1]), e[2] / c.sigma_s]
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    return {"clock_s": rms(e_t), "azimuth_deg": rms(e_az), "range_m": rms(e_r), "z": rms(z),
            "n": len(e_t), "gauge": "adsb", "cpu_s": cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radars", type=int, default=12)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--adsb", type=float, default=0.75)
    args = ap.parse_args()
    d = world(args)
    truth = json.loads((d / "truth.json").read_text())
    base = RunSettings()
    rows = {"network": base, "adsb": dataclasses.replace(base, reference="adsb"),
            "adsb+known": measurement.known_from_truth(
                truth, dataclasses.replace(base, reference="adsb", adsb_height_model=False))}
    print(f"world: {d.name}, {truth.get('n_plots', '?')} plots")
    print(f"{'row':<18}{'radars':>7}{'clock ms':>10}{'az mdeg':>9}{'range m':>9}{'err/sd':>8}{'cpu s':>8}  gauge")
    for name, s in rows.items():
        t = time.process_time()
        res = run_mod.run(d / "store.duckdb", s)
        cpu = time.process_time() - t
        e = errors(res.output, truth, absolute=s.reference == "adsb")
        print(f"{name:<18}{e['n']:>7}{e['clock_s'] * 1e3:>10.2f}{e['azimuth_deg'] * 1e3:>9.3f}"
              f"{e['range_m']:>9.2f}{e['z']:>8.2f}{cpu:>8.1f}  {e['gauge']}")
    for name, s in (("anchors alone", rows["adsb"]), ("anchors (known)", rows["adsb+known"])):
        e = anchor_errors(d, s, truth)
        print(f"{name:<18}{e['n']:>7}{e['clock_s'] * 1e3:>10.2f}{e['azimuth_deg'] * 1e3:>9.3f}"
              f"{e['range_m']:>9.2f}{e['z']:>8.2f}{e['cpu_s']:>8.1f}  {e['gauge']}")
    print("targets: clock <= 10 ms, azimuth <= 1.2 mdeg, range <= 3 m, err/sd <= 1.5 (adsb rows)")


if __name__ == "__main__":
    main()
