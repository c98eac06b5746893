"""Recovery in each simulated world: azimuth / range / clock RMS and range error/sigma.

Every world is the default scenario plus one real-world effect (or all of them),
each run with the settings given (e.g. today's straight-ray model, the
measurement model with known values, and the shipped default that estimates it
jointly).  Prints one row per (world, settings, seed): RMS errors, RMS of
error/sigma for azimuth and range, CPU seconds of the run, and the estimated
refractivity N0 and QNH / ISA deviation against the truth ('=' after a value:
kept at its setting, not estimated; '~': held near its setting by its prior).

Usage: python benchmarks/worlds.py [--seeds 1] [--radars 8] [--hours 0.5]
       [--worlds nominal,refraction,...] [--settings straight,model,joint]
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
    """'straight': the first release's model (straight rays, pressure altitude placed as FL x 100 ft,
    no transponder offsets, standard errors not clustered);
    'model': the measurement model with the world's true known values (uniform part), with the
    joint solve's per-aircraft offsets and clustered standard errors;
    'default' / 'joint': RunSettings() as shipped (refraction from N0 315, standard
    atmosphere, estimated jointly where the data determine them; transponder offsets)."""
    from pipeline.estimate.measurement import known_from_truth
    from pipeline.settings import RunSettings
    if name == "straight":
        return RunSettings(refractivity_n0=0.0, estimate_refractivity=False, estimate_height_model=False,
                           transponder_sigma_m=0.0, cluster_standard_errors=False)
    if name in ("default", "joint", "trueheight"):
        return RunSettings()
    return known_from_truth(truth)


def figures(output, truth: dict) -> dict:
    """RMS errors over estimable radars and the RMS of range error / sigma."""
    from pipeline.demo import compare_with_truth
    _, rows, rms = compare_with_truth(output, truth)
    z = [r[7] / r[8] for r in rows if r[7] is not None and np.isfinite(r[7])]
    z_az = [r[3] / r[4] for r in rows if r[3] is not None and np.isfinite(r[3])]
    rms_z = lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")
    return {**rms, "range_z_rms": rms_z(z), "azimuth_z_rms": rms_z(z_az), "z_az": z_az, "z_range": z}


def model_figures(output, truth: dict) -> str:
    """Estimated N0, QNH and dT against the truth ('=': kept at its setting)."""
    net, inc = output.network, output.increment
    eff = truth.get("effects", {})
    true_n0 = float(eff.get("refraction", {}).get("n0", 0.0))
    atm = eff.get("atmosphere", {}) if eff.get("pressure_altitude") else {}
    est = set(inc.global_names)
    # '=': kept at its setting (known); '~': held near it by its prior (not determined by the fragments).
    mark = lambda n: "=" if n not in est else "~" if n in inc.fixed_globals else ""
    n0 = net.refraction.n0 if net.refraction is not None else 0.0
    out = f"N0 {n0:6.1f}{mark('refractivity_n0'):1s}/{true_n0:5.1f}"
    if atm:
        hm = net.height_model
        out += (f"  QNH {hm.qnh_hpa:7.2f}{mark('qnh_hpa'):1s}/{float(atm['qnh_hpa']):7.2f}"
                f"  dT {hm.isa_deviation_k:5.2f}{mark('isa_deviation_k'):1s}/{float(atm['isa_deviation_k']):5.2f}")
        for name, short in (("qnh_gradient_east_hpa_per_100km", "dQNH/dE"), ("isa_deviation_rate_k_per_h", "dT/dt")):
            out += f"  {short} {getattr(hm, name):5.2f}{mark(name):1s}/{float(atm.get(name, 0.0)):5.2f}"
    return out


def world_config(spec: dict) -> dict:
    from pipeline.sim.config import REALISTIC_ATMOSPHERE
    out = dict(spec)
    if out.get("atmosphere") == "realistic":
        out["atmosphere"] = dict(REALISTIC_ATMOSPHERE)
    return out


def true_height_model(truth: dict, since_1970: bool = False):
    """The world's full atmosphere (gradients and rates) as a HeightModel.

    Its reference time is the simulator's start (0 s); ``since_1970`` moves it
    to the run's clock (s since 1970), where the start is ``truth['start_time']``.
    """
    import datetime as dt
    from pipeline.estimate.heights import HeightModel
    atm = truth["effects"]["atmosphere"]
    fields = {k: float(atm[k]) for k in HeightModel.names() if k in atm}
    if since_1970:
        start = dt.datetime.fromisoformat(truth["start_time"].replace("Z", "+00:00")).timestamp()
        fields["ref_time_s"] = fields.get("ref_time_s", 0.0) + start
    return HeightModel(**fields)


def true_heights_m(table, truth: dict):
    """Heights (m) of the plots from the world's full atmosphere at their stored lat/lon and time.

    The stored place was computed with FL x 100 ft as height (km off at most): ample for a
    gradient's argument.  Time: the plot's time stamp (radar clock, <= 1.5 s off), s since 1970.
    """
    hm = true_height_model(truth, since_1970=True)
    t_s = table.column("time").cast("int64").to_numpy() * 1e-6
    return hm.height_m(table.column("pressure_altitude_ft").to_numpy(), table.column("lat_deg").to_numpy(),
                       table.column("lon_deg").to_numpy(), t_s)


def placed_plots(folder: Path, name: str, settings, truth: dict | None = None) -> Path:
    """The plot file to ingest: as simulated, or, for a pressure-altitude world, with
    ``altitude_m`` filled as the store cannot yet hold pressure-only plots: FL x 100 ft
    ('straight', today's ASTERIX path) or the run's uniform height model ('model');
    'joint'/'default' ingest the pressure-only plots and estimate the height model;
    'truth' / 'trueheight' (diagnosis): altitude_m from the world's full atmosphere (with its
    gradients and rates) at the plot's stored place and time, the refractivity known
    ('truth') or estimated ('trueheight')."""
    import pyarrow.parquet as pq
    from pipeline.estimate.measurement import height_model_of
    src = folder / "plots.parquet"
    if name in ("joint", "default"):
        return src
    table = pq.read_table(src)
    if "pressure_altitude_ft" not in table.column_names:
        return src
    ft = table.column("pressure_altitude_ft").to_numpy()
    if name in ("truth", "trueheight"):
        alt = true_heights_m(table, truth)
    else:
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
    ap.add_argument("--seeds", default="1", help="comma-separated seeds")
    ap.add_argument("--radars", type=int, default=8)
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--settings", default="straight,model,joint")
    args = ap.parse_args()
    print(f"{'world':24s} {'settings':9s} {'seed':>4s} {'az RMS deg':>10s} {'range RMS m':>11s} "
          f"{'az err/sig':>10s} {'range err/sig':>13s} {'clock RMS ms':>12s} {'run CPU s':>9s}  model",
          flush=True)
    pooled: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for world, seed in ((w, int(sd)) for w in args.worlds.split(",") for sd in args.seeds.split(",")):
            folder = Path(tmp) / f"{world}-{seed}"
            sim.simulate(folder, seed=seed, n_radars=args.radars, hours=args.hours,
                         **world_config(WORLDS[world]))
            truth = json.loads((folder / "truth.json").read_text())
            for name in args.settings.split(","):
                settings = settings_for(name, truth)
                db = folder / f"{name}.duckdb"
                ingest.ingest(db, [str(placed_plots(folder, name, settings, truth))], folder / "sites.csv")
                t0 = time.process_time()
                out = run_mod.run(db, settings).output
                run_s = time.process_time() - t0
                f = figures(out, truth)
                print(f"{world:24s} {name:9s} {seed:4d} {f['azimuth_deg']:10.5f} {f['range_m']:11.2f} "
                      f"{f['azimuth_z_rms']:10.2f} {f['range_z_rms']:13.2f} {f['time_offset_s'] * 1e3:12.1f} "
                      f"{run_s:9.1f}  {model_figures(out, truth)}", flush=True)
                pooled.setdefault((world, name), []).append(f)
    # Calibration of the standard errors over all seeds: RMS of error/sigma pooled over radars and seeds.
    print("\npooled over seeds: world, settings, seeds, azimuth err/sigma RMS, range err/sigma RMS")
    for (world, name), fs in pooled.items():
        za = np.concatenate([f["z_az"] for f in fs])
        zr = np.concatenate([f["z_range"] for f in fs])
        print(f"{world:24s} {name:9s} {len(fs):4d} {np.sqrt(np.mean(za ** 2)):10.2f} {np.sqrt(np.mean(zr ** 2)):13.2f}")


if __name__ == "__main__":
    main()
