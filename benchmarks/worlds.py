"""Recovery in each simulated world: azimuth / range / clock RMS and range error/sigma.

Every world is the default scenario plus one real-world effect (or all of them),
each run with the settings given (e.g. today's straight-ray model, and the
measurement model with known values).  Prints one row per (world, settings).

Usage: python benchmarks/worlds.py [--seed 1] [--radars 8] [--hours 0.5]
       [--worlds nominal,refraction,...] [--settings straight,model]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WORLDS = {
    "nominal": {},
    "pressure": {"pressure_altitude": True, "atmosphere": "realistic"},
    "refraction": {"refraction_n0": 315.0},
    "transponder": {"transponder_delay_sigma_m": 25.0},
    "refraction+transponder": {"refraction_n0": 315.0, "transponder_delay_sigma_m": 25.0},
    "realistic": {"realistic": True},
}


def settings_for(name: str, truth: dict):
    """'straight': today's model (straight rays, pressure altitude placed as given);
    'model': the measurement model with the world's true known values (uniform part);
    'default': RunSettings() as shipped (refraction N0 315, standard atmosphere)."""
    from pipeline.estimate.measurement import known_from_truth
    from pipeline.settings import RunSettings
    if name == "straight":
        return RunSettings(refractivity_n0=0.0)
    if name == "default":
        return RunSettings()
    return known_from_truth(truth)


def figures(output, truth: dict) -> dict:
    """RMS errors over estimable radars and the RMS of range error / sigma."""
    from pipeline.demo import compare_with_truth
    _, rows, rms = compare_with_truth(output, truth)
    z = [r[7] / r[8] for r in rows if r[7] is not None and np.isfinite(r[7])]
    return {**rms, "range_z_rms": float(np.sqrt(np.mean(np.square(z)))) if z else float("nan")}


def world_config(spec: dict) -> dict:
    from pipeline.sim.config import REALISTIC_ATMOSPHERE
    out = dict(spec)
    if out.get("atmosphere") == "realistic":
        out["atmosphere"] = dict(REALISTIC_ATMOSPHERE)
    return out


def placed_plots(folder: Path, name: str, settings) -> Path:
    """The plot file to ingest: as simulated, or, for a pressure-altitude world, with
    ``altitude_m`` filled as the store cannot yet hold pressure-only plots: FL x 100 ft
    ('straight', today's ASTERIX path) or the run's uniform height model ('model')."""
    import pyarrow.parquet as pq
    from pipeline.estimate.measurement import height_model_of
    src = folder / "plots.parquet"
    table = pq.read_table(src)
    if "pressure_altitude_ft" not in table.column_names:
        return src
    ft = table.column("pressure_altitude_ft").to_numpy()
    alt = ft * 0.3048 if name == "straight" else height_model_of(settings).height_m(ft)
    out = folder / f"plots-{name}.parquet"
    i = table.column_names.index("altitude_m")
    pq.write_table(table.set_column(i, "altitude_m", [alt]).drop(["pressure_altitude_ft"]), out)
    return out


def main() -> None:
    from pipeline import run as run_mod
    from pipeline import sim
    from pipeline.store import ingest
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--radars", type=int, default=8)
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--settings", default="straight,model")
    args = ap.parse_args()
    print(f"{'world':24s} {'settings':9s} {'az RMS deg':>10s} {'range RMS m':>11s} "
          f"{'range err/sig':>13s} {'clock RMS ms':>12s} {'run s':>7s}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for world in args.worlds.split(","):
            folder = Path(tmp) / world
            sim.simulate(folder, seed=args.seed, n_radars=args.radars, hours=args.hours,
                         **world_config(WORLDS[world]))
            truth = json.loads((folder / "truth.json").read_text())
            for name in args.settings.split(","):
                settings = settings_for(name, truth)
                db = folder / f"{name}.duckdb"
                ingest.ingest(db, [str(placed_plots(folder, name, settings))], folder / "sites.csv")
                t0 = time.perf_counter()
                out = run_mod.run(db, settings).output
                run_s = time.perf_counter() - t0
                f = figures(out, truth)
                print(f"{world:24s} {name:9s} {f['azimuth_deg']:10.5f} {f['range_m']:11.2f} "
                      f"{f['range_z_rms']:13.2f} {f['time_offset_s'] * 1e3:12.1f} {run_s:7.1f}", flush=True)


if __name__ == "__main__":
    main()
