"""Honest uncertainty: over N seeds of the default scenario, the share of estimates
within 2 sigma of the truth (target >= 90%), for azimuth, range and clock offset.

Usage: python benchmarks/coverage.py [--seeds 10] [--hours 1.0]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from pipeline.store import ingest
    from pipeline import run as run_mod
    from pipeline import sim as simulate
    from pipeline.demo import compare_with_truth
    from pipeline.settings import RunSettings
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args()
    z = {"azimuth": [], "range": [], "time": []}
    rms_all = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, args.seeds + 1):
            folder = Path(tmp) / f"s{seed}"
            simulate.simulate(folder, seed=seed, hours=args.hours)
            db = folder / "db.duckdb"
            ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
            res = run_mod.run(db, RunSettings())
            out = res.output
            truth = {r["radar_id"]: r for r in simulate_truth(folder)["radars"]}
            cols, rows, rms = compare_with_truth(out, simulate_truth(folder))
            rms_all.append(rms)
            ids = out.network.radar_ids
            true_dt = np.array([truth[r]["time_offset_s"] for r in ids])
            m = out.timing.estimable
            true_dt = true_dt - true_dt[m].mean()
            for i, rid in enumerate(ids):
                if out.increment.estimable[i]:
                    z["azimuth"].append((out.biases.azimuth_deg[i] - truth[rid]["azimuth_bias_deg"])
                                        / out.increment.sigma(i, 0))
                    z["range"].append((out.biases.range_m[i] - truth[rid]["range_bias_m"])
                                      / out.increment.sigma(i, 1))
                if m[i]:
                    z["time"].append((out.timing.offset_s[i] - true_dt[i]) / out.timing.sigma_s[i])
            print(f"seed {seed}: RMS az {rms['azimuth_deg']:.5f} deg, range {rms['range_m']:.2f} m, "
                  f"clock {rms['time_offset_s'] * 1e3:.1f} ms", flush=True)
    for k, v in z.items():
        v = np.abs(np.array(v))
        print(f"{k}: {np.mean(v <= 2) * 100:.1f}% of {len(v)} estimates within 2 sigma "
              f"(RMS of error/sigma {np.sqrt(np.mean(v ** 2)):.2f})")
    worst = {k: max(r[k] for r in rms_all) for k in rms_all[0]}
    print(f"worst seed RMS: az {worst['azimuth_deg']:.5f} deg, range {worst['range_m']:.2f} m, "
          f"clock {worst['time_offset_s'] * 1e3:.1f} ms")


def simulate_truth(folder: Path) -> dict:
    import json
    return json.loads((folder / "truth.json").read_text())


if __name__ == "__main__":
    main()
