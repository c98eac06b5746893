"""The bias estimates against the cross-track Cramér-Rao bound, in simulated worlds with known truth.

For each seed of each world (``realistic``: the simulator's realistic hour, with
pressure altitude in a non-standard atmosphere, refraction, transponder delays,
terminal-area climbs, turns and speed changes; ``nominal``: the paper's hour)
the world is simulated, calibrated as ``coverage.py`` runs it (realistic: the
shipped defaults; nominal: its straight rays known), and the bound is built at
the truth with the project's own model code:

* the plots are aligned (``align.align``) with the true biases, the true
  refraction and the world's whole atmosphere (gradients and rates), and the
  radars' true noise (a :class:`NoiseModel` of the truth, not the estimated
  one); the groups are the run's usable ones of its estimable radars;
* the solve's Jacobian (``solve_base.model``) at that point gives each group's
  cross-track columns of the radar biases and of the run's global parameters
  (refractivity N0 and the height model's ten, where the run has them);
* ``observability.line_information`` profiles out each fragment's line
  (position and heading), each aircraft's range offset (zero-mean, the
  world's own transponder sigma: 25 m realistic, none nominal), and
  ``bound_covariance`` the global parameters with the run's priors on them
  (its ``*_prior_sigma_*`` settings: without them QNH and the geoid offset are
  not determined at all).

Two bounds are printed:

``plot`` (the Cramér-Rao bound): every plot's cross-track coordinate about its
fragment's straight line, independent Gaussian noise of the radar's true range
and azimuth noise projected on the line's normal (``NoiseModel.variance_along``);
the heading's information from the plots' spread along their groups.  It
conditions on: straight fragments (those the run's gate keeps), a bias moving
all plots of a group by its displacement at their centroid (the solve's
Jacobian, which neglects the change of that displacement along a group),
plot noise independent and Gaussian, outliers absent, the aircraft offsets
Gaussian, and the run's priors on the global parameters; and on nothing
along the track (the clock offsets are not bounded here).

``solve``: the same with the solve's own reduction (centroids, the heading's
uncertainty as extra per-group variance; ``lines.cross_track``) at the true
noise: the best the solve's model can give.

Printed per kind: the RMS over radars and seeds of the run's error over
sqrt(bound) (target <= 1.2) and of its own sigma over sqrt(bound); and, per
seed, the common mode of the range biases (their mean over the radars): its
error against the bound's and the run's sigma of it.

Usage: python benchmarks/crb.py [--seeds 3] [--first-seed 1] [--hours 1.0] [--radars 12] [--aircraft 200]
                                [--worlds realistic,nominal]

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
from worlds import true_height_model  # noqa: E402

KINDS = ("azimuth", "range")


def run_world(folder: Path, seed: int, args, realistic: bool):
    """(truth, store path, settings, run output): the realistic world as shipped, the nominal one with its model known."""
    return calibrated_world(folder, seed, args.hours, args.radars, args.aircraft, realistic, known=not realistic)


def true_network(con, settings, truth: dict):
    """The stored network with the world's refraction and whole atmosphere (registered for the plot SQL)."""
    from pipeline import run as run_mod
    from pipeline.estimate import heights
    from pipeline.estimate.refraction import Refraction
    network = run_mod.measured_network(con, settings)
    eff = truth.get("effects", {})
    n0 = float(eff.get("refraction", {}).get("n0", 0.0))
    network.refraction = Refraction(n0, float(eff["refraction"]["scale_height_m"])) if n0 > 0 else None
    if eff.get("pressure_altitude"):
        network.height_model = true_height_model(truth, since_1970=True)
        heights.register_sql(con, network.height_model, network)
    return network


def true_biases_and_noise(network, truth: dict):
    """(Biases, NoiseModel) of the world's radars in the network's order."""
    from pipeline.estimate.model import Biases
    from pipeline.estimate.noise import NoiseModel
    by_id = {r["radar_id"]: r for r in truth["radars"]}
    rows = [by_id[r] for r in network.radar_ids]
    col = lambda name: np.array([float(r.get(name, 0.0)) for r in rows])
    biases = Biases(col("azimuth_bias_deg"), col("range_bias_m"), col("range_gain"))
    noise = NoiseModel(col("range_noise_m"), col("azimuth_noise_deg"), np.ones(len(rows), np.int64),
                       np.array([s.height_m for s in network.sites]))
    return biases, noise


def plot_terms(al, sel, network, noise):
    """Per selected group: plot weight n/var_cross (1/m^2), along-track place (m), heading information.

    ``var_cross``: the true per-plot noise variance across the fragment's line
    (m^2); the heading information (1/rad^2 per group) is the plots' spread
    along the group times that weight.
    """
    from pipeline import geodesy
    fid, radar = al.g_fid[sel], al.g_radar[sel]
    basis = al.f_basis[fid]
    lat, lon, h = al.f_centre[fid, 0], al.f_centre[fid, 1], al.f_centre[fid, 2]
    f_ecef = np.stack(geodesy.geodetic_to_ecef(lat, lon, h), -1)
    site_en = np.einsum("gij,gj->gi", basis[:, :2, :], network.frames.ecef[radar] - f_ecef)
    en = al.g_en[sel]
    radial = en - site_en
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1), 1.0)[:, None]
    nf, df = al.f_normal_en[fid], al.direction_en()[fid]
    var_cross = noise.variance_along(radar, nf, radial, al.g_polar[sel, 0], al.g_polar[sel, 2])
    n = al.g_n[sel].astype(float)
    w = n / var_cross
    spread = np.einsum("gi,gij,gj->g", df, al.g_cov[sel], df)
    return w, np.einsum("gi,gi->g", en, df), w * spread


def bounds(db, settings, truth: dict, out) -> dict:
    """{'plot': cov, 'solve': cov} (P, P) at the truth, and the radar parameter count, for the run ``out``."""
    from pipeline.estimate import align as align_mod
    from pipeline.estimate import joint as joint_mod
    from pipeline.estimate import observability as obs
    from pipeline.estimate.solve_base import Problem, aircraft_index, model
    from pipeline.estimate.solve_normal import jacobian_matrix
    from pipeline.store.db import connect
    con = connect(db, read_only=True)
    try:
        network = true_network(con, settings, truth)
        biases, noise = true_biases_and_noise(network, truth)
        align_mod.form_groups(con, settings)
        joint = joint_mod.setup(con, network, settings)
        active = out.increment.estimable.copy()
        al = align_mod.align(con, network, biases, settings, noise_model=noise, excluded_radars=~active)
    finally:
        con.close()
    k, R = out.increment.k, len(network)
    names = list(joint.candidates)
    groups = obs.usable_groups(al, active)
    sel = groups.sel
    mask = np.r_[np.repeat(active, k), np.ones(len(names), bool)]
    problem = Problem(network, biases, al, sel, k, settings, mask, joint, names)
    ridx, e_fun, jac_fun, jacg_fun = model(problem)
    zeros, d_glob = np.zeros(len(sel)), np.zeros(len(names))
    e0 = e_fun(zeros, zeros, zeros, d_glob)
    J, Jg = jac_fun(zeros, zeros, zeros, e0, d_glob), jacg_fun(zeros, zeros, zeros, e0, d_glob)
    full = jacobian_matrix(ridx, J, Jg, k, problem.n_params).toarray()
    _, fid = np.unique(al.g_fid[sel], return_inverse=True)
    air_index, n_air, _ = aircraft_index(al, sel)
    sigma_a = float(truth.get("effects", {}).get("transponder", {}).get("sigma_m", 0.0))
    air = dict(ja=J[:, 1], air_index=air_index, n_air=n_air,
               air_inv_prior=1.0 / sigma_a ** 2 if sigma_a > 0 else 0.0)
    prior = (joint_mod.anchor_terms(joint.anchors, network, biases, k, names)[0]
             if joint.anchors else None)
    w_plot, along, heading = plot_terms(al, sel, network, noise)
    heading_f = np.bincount(fid, weights=heading, minlength=int(fid.max()) + 1)
    info_plot = obs.line_information(fid, full, w_plot, along_m=along, heading_info=heading_f, **air)
    info_solve = obs.line_information(fid, full, problem.base_weights(), **air)
    return {"plot": obs.bound_covariance(info_plot, mask, prior),
            "solve": obs.bound_covariance(info_solve, mask, prior), "nRk": R * k}


def one_seed(folder: Path, seed: int, args, realistic: bool) -> dict:
    """Per kind the run's errors, its sigmas and both bounds' sigmas over the estimable radars."""
    truth, db, settings, out = run_world(folder, seed, args, realistic)
    b = bounds(db, settings, truth, out)
    inc, k = out.increment, out.increment.k
    by_id = {r["radar_id"]: r for r in truth["radars"]}
    ids = out.network.radar_ids
    est = np.flatnonzero(inc.estimable)
    res = {}
    for j, (kind, est_of, true_key) in enumerate((("azimuth", out.biases.azimuth_deg, "azimuth_bias_deg"),
                                                  ("range", out.biases.range_m, "range_bias_m"))):
        idx = est * k + j
        res[kind] = {"err": np.array([est_of[i] - by_id[ids[i]][true_key] for i in est]),
                     "sigma": np.sqrt(np.diag(inc.cov)[idx]),
                     "plot": np.sqrt(np.diag(b["plot"])[idx]), "solve": np.sqrt(np.diag(b["solve"])[idx])}
    # The common mode of the range biases: the mean over the estimable radars.
    v = np.zeros(b["nRk"])
    v[est * k + 1] = 1.0 / len(est)
    sd = lambda c: float(np.sqrt(v @ np.nan_to_num(c[:b["nRk"], :b["nRk"]]) @ v))
    res["common"] = {"err": float(res["range"]["err"].mean()), "sigma": sd(inc.cov),
                     "sigma_model": sd(inc.cov_model), "plot": sd(b["plot"])}
    return res


def rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--radars", type=int, default=12)
    ap.add_argument("--aircraft", type=int, default=200)
    ap.add_argument("--worlds", default="realistic,nominal")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for world in args.worlds.split(","):
            pooled = {k: {"err": [], "sigma": [], "plot": [], "solve": []} for k in KINDS}
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                r = one_seed(Path(tmp) / f"{world}-{seed}", seed, args, world == "realistic")
                for k in KINDS:
                    for key in pooled[k]:
                        pooled[k][key].append(r[k][key])
                c = r["common"]
                print(f"{world} seed {seed}: " + "; ".join(
                    f"{k} err/crb {rms(r[k]['err'] / r[k]['plot']):.2f}, sigma/crb "
                    f"{rms(r[k]['sigma'] / r[k]['plot']):.2f}, solve-bound/crb "
                    f"{rms(r[k]['solve'] / r[k]['plot']):.2f}" for k in KINDS)
                    + f"; range common mode err {c['err']:+.2f} m, crb {c['plot']:.2f} m, run sigma "
                    f"{c['sigma']:.2f} m (not clustered {c['sigma_model']:.2f} m)", flush=True)
            print(f"{world} world, {args.seeds} seeds, {args.hours} h, {args.radars} radars "
                  f"(RMS over radars and seeds; crb = sqrt of the plot-level bound)")
            for k in KINDS:
                p = {key: np.concatenate(v) for key, v in pooled[k].items()}
                ratio = rms(p["err"] / p["plot"])
                print(f"  {k}: error/crb {ratio:.2f} ({'meets' if ratio <= 1.2 else 'misses'} <= 1.2), "
                      f"sigma/crb {rms(p['sigma'] / p['plot']):.2f}, error/solve-bound "
                      f"{rms(p['err'] / p['solve']):.2f}, solve-bound/crb {rms(p['solve'] / p['plot']):.2f}, "
                      f"crb RMS {rms(p['plot']):.3g} {'deg' if k == 'azimuth' else 'm'}", flush=True)


if __name__ == "__main__":
    main()
