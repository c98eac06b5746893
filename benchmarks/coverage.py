"""Honest uncertainty: over N seeds, per parameter kind (azimuth, range, clock offset),
the RMS of error/sigma (target within [0.7, 1.4]) and the share of estimates within
2 sigma of the truth (target >= 90%).

Usage: python benchmarks/coverage.py [--seeds 10] [--hours 1.0] [--radars 12]
                                     [--aircraft 200] [--realistic] [--known-from-truth]
                                     [--first-seed 1]

``--realistic``: the simulator's realistic world (pressure altitude in a
non-standard atmosphere, refraction, transponder delays, speed changes).
``--known-from-truth``: run with the measurement model the world was made
with (``measurement.known_from_truth``: the uniform atmosphere and the
refractivity) where the run does not estimate it; the default (paper's)
world is always run so (straight rays, as ``make demo``).  With clock anchors absent
the clock truth is compared in the run's gauge (mean zero over the estimable
radars).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _data import calibrated_world  # noqa: E402

KINDS = ("azimuth", "range", "clock")


def one_seed(folder: Path, seed: int, args) -> tuple[dict, dict]:
    """(z-scores per kind, RMS errors) of one simulated world."""
    from pipeline.demo import compare_with_truth
    # The paper's world has straight rays: it is run as the demo runs it (its measurement model known).
    truth, _, _, out = calibrated_world(folder, seed, args.hours, args.radars, args.aircraft, args.realistic,
                                        known=args.known_from_truth or not args.realistic)
    by_id = {r["radar_id"]: r for r in truth["radars"]}
    ids = out.network.radar_ids
    true_dt = np.array([by_id[r]["time_offset_s"] for r in ids])
    t = out.timing
    if not t.absolute:
        true_dt = true_dt - true_dt[t.estimable].mean()
    z = {k: [] for k in KINDS}
    for i, rid in enumerate(ids):
        if out.increment.estimable[i]:
            z["azimuth"].append((out.biases.azimuth_deg[i] - by_id[rid]["azimuth_bias_deg"])
                                / out.increment.sigma(i, 0))
            z["range"].append((out.biases.range_m[i] - by_id[rid]["range_bias_m"]) / out.increment.sigma(i, 1))
        if t.estimable[i]:
            z["clock"].append((t.offset_s[i] - true_dt[i]) / t.sigma_s[i])
    return z, compare_with_truth(out, truth)[2]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--radars", type=int, default=12)
    ap.add_argument("--aircraft", type=int, default=200)
    ap.add_argument("--realistic", action="store_true", help="the simulator's realistic world")
    ap.add_argument("--known-from-truth", action="store_true",
                    help="run with the world's measurement model (atmosphere, refractivity) as known values")
    args = ap.parse_args()
    z = {k: [] for k in KINDS}
    rms_all = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            zs, rms = one_seed(Path(tmp) / f"s{seed}", seed, args)
            for k in KINDS:
                z[k] += zs[k]
            rms_all.append(rms)
            print(f"seed {seed}: RMS az {rms['azimuth_deg']:.5f} deg, range {rms['range_m']:.2f} m, "
                  f"clock {rms['time_offset_s'] * 1e3:.1f} ms; RMS error/sigma "
                  + ", ".join(f"{k} {np.sqrt(np.mean(np.square(zs[k]))):.2f}" for k in KINDS), flush=True)
    world = "realistic" if args.realistic else "default"
    print(f"{world} world, {args.seeds} seeds, {args.hours} h, {args.radars} radars"
          + (", measurement model known from the truth" if args.known_from_truth or not args.realistic else ""))
    for k in KINDS:
        v = np.abs(np.array(z[k]))
        rms_z = np.sqrt(np.mean(v ** 2))
        within = np.mean(v <= 2) * 100
        ok = 0.7 <= rms_z <= 1.4 and within >= 90.0
        print(f"{k}: RMS of error/sigma {rms_z:.2f}, {within:.1f}% of {len(v)} estimates within 2 sigma "
              f"({'meets' if ok else 'misses'} the target [0.7, 1.4], >= 90%)")
    worst = {k: max(r[k] for r in rms_all) for k in rms_all[0]}
    print(f"worst seed RMS: az {worst['azimuth_deg']:.5f} deg, range {worst['range_m']:.2f} m, "
          f"clock {worst['time_offset_s'] * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
