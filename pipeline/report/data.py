"""What the HTML report shows, read from the store and computed from it.

Entry point: :func:`gather` (one open read-only connection, one run id).
Every query is a named file under ``sql/report/``; values are bound, never
formatted into the SQL.  Besides reading result tables this module recomputes
two things from the raw stored plots:

* the before/after tracks of a few used fragments: the raw plots placed on
  WGS84 from their own polar coordinates, uncorrected and corrected by the
  run's biases (correcting subtracts the bias), in east-north-up metres at the
  fragment centre;
* for the radar pair with most shared fragments, the cross-track offset
  observed *before* correction (``d_raw_m``: the raw plots' centroids of both
  radars projected on the fragment normal) and the offset the estimated biases
  predict at the same place (``d_pred_m``), beside the final residual.  Both
  are in the fragment's final frame; the stored ``alignment_pair.d_m`` is the
  uncorrected offset in the first iteration's frame, whose heading the biases
  had rotated, so the report recomputes it in one frame for the picture.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from pipeline import geodesy
from pipeline.store import sqlfiles
from pipeline.estimate.model import Biases, Network, corrected_ecef
from pipeline.estimate import heights
from pipeline.estimate.heights import HeightModel
from pipeline.estimate.refraction import Refraction
from pipeline.store.sites import Site

N_SAMPLE_FRAGMENTS = 3
SAMPLE_CANDIDATES = 400
SAMPLE_MIN_SEPARATION_M = 150e3


def rows(con, name: str, **params) -> list[dict]:
    """Rows of ``sql/report/<name>.sql`` as dicts."""
    rel = con.execute(sqlfiles.load(f"report/{name}"), params)
    cols = [d[0] for d in rel.description]
    return [dict(zip(cols, r)) for r in rel.fetchall()]


def columns(con, name: str, **params) -> dict[str, np.ndarray]:
    """Columns of ``sql/report/<name>.sql`` as numpy arrays (NULL floats become NaN)."""
    out = {}
    for key, val in con.execute(sqlfiles.load(f"report/{name}"), params).fetchnumpy().items():
        if isinstance(val, np.ma.MaskedArray):
            val = val.filled(np.nan) if val.dtype.kind == "f" else val.astype(object).filled(None)
        out[key] = np.asarray(val)
    return out


@dataclass
class ReportData:
    run_id: int
    run: dict
    settings: dict
    input_files: list
    ingested: list[dict]
    span: dict
    iterations: list[dict]
    rejections: list[dict]
    radars: list[dict]
    pair_times: list[dict]
    alerts: list[dict]
    sites: list[Site]
    coverage_m: dict[str, float]
    centres: dict[str, np.ndarray]
    samples: list[dict] = field(default_factory=list)
    pair: dict | None = None
    residual_norm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    history: list[dict] = field(default_factory=list)
    height_model: list[dict] = field(default_factory=list)   # the run's measurement model (height_model table)
    adsb_residuals: list[dict] = field(default_factory=list)   # adsb_residual rows (--reference adsb)

    @property
    def history_runs(self) -> list[int]:
        return sorted({r["run_id"] for r in self.history})


def _biases(network: Network, radars: list[dict]) -> tuple[Biases, set[str]]:
    """The run's biases in network order; radars without an estimate get zero (uncorrected)."""
    b = Biases.zeros(len(network))
    index = network.index()
    corrected = set()
    for r in radars:
        i = index.get(r["radar_id"])
        if i is None or not r["estimable"] or r["azimuth_bias_deg"] is None or r["range_bias_m"] is None:
            continue
        b.azimuth_deg[i] = r["azimuth_bias_deg"]
        b.range_m[i] = r["range_bias_m"]
        b.range_gain[i] = r["range_gain"] or 0.0
        corrected.add(r["radar_id"])
    return b, corrected


def _enu(network: Network, biases: Biases | None, idx, p: dict):
    """East, north (m) of plots at their fragment centre; corrected when biases is given.

    Uncorrected plots are placed as the run placed them before any bias: through
    its measurement model (refraction), with zero biases.
    """
    biases = Biases.zeros(len(network)) if biases is None else biases
    x, y, z = corrected_ecef(network, biases, idx, p["range_m"], p["azimuth_deg"], p["height_m"])
    e, n, _ = geodesy.ecef_to_enu(x, y, z, p["centre_lat_deg"], p["centre_lon_deg"], p["centre_h_m"])
    return e, n


def _pick_samples(cands: list[dict]) -> list[dict]:
    """A few candidates far apart (in the order given), filled up in order if too few."""
    chosen: list[dict] = []
    for c in cands:
        if len(chosen) >= N_SAMPLE_FRAGMENTS:
            break
        far = True
        for o in chosen:
            dlat = math.radians(c["centre_lat_deg"] - o["centre_lat_deg"])
            dlon = math.radians(c["centre_lon_deg"] - o["centre_lon_deg"]) * math.cos(
                math.radians(o["centre_lat_deg"]))
            if 6.371e6 * math.hypot(dlat, dlon) < SAMPLE_MIN_SEPARATION_M:
                far = False
                break
        if far:
            chosen.append(c)
    for c in cands:
        if len(chosen) >= N_SAMPLE_FRAGMENTS:
            break
        if c not in chosen:
            chosen.append(c)
    return chosen


def sample_tracks(con, run_id: int, network: Network, biases: Biases, corrected: set[str]) -> list[dict]:
    """Raw and corrected ENU tracks of a few used fragments seen by several radars."""
    cands = rows(con, "sample_fragments", run_id=run_id, limit=SAMPLE_CANDIDATES)
    chosen = _pick_samples([c for c in cands if c["centre_lat_deg"] is not None])
    if not chosen:
        return []
    p = columns(con, "fragment_plots", run_id=run_id, fragment_ids=[int(c["fragment_id"]) for c in chosen],
                radars=None)
    index = network.index()
    idx = np.array([index[r] for r in p["radar_id"]], dtype=np.int64)
    e_raw, n_raw = _enu(network, None, idx, p)
    e_cor, n_cor = _enu(network, biases, idx, p)
    out = []
    for c in chosen:
        in_f = p["fragment_id"] == c["fragment_id"]
        tracks = []
        for rid in sorted(set(p["radar_id"][in_f])):
            m = in_f & (p["radar_id"] == rid)
            tracks.append({"radar_id": rid, "corrected": rid in corrected,
                           "e_raw": e_raw[m], "n_raw": n_raw[m], "e_cor": e_cor[m], "n_cor": n_cor[m]})
        out.append({"fragment_id": int(c["fragment_id"]), "aircraft_id": c["aircraft_id"],
                    "start_time": c["start_time"], "end_time": c["end_time"],
                    "heading_deg": c["heading_deg"], "n_plots": int(in_f.sum()),
                    "title": f"fragment {c['fragment_id']} ({c['aircraft_id']})", "tracks": tracks})
    return out


def _shift_along_normal(network: Network, biases: Biases, i: int, rng, az, h, nvec):
    """<P(measured polar) - P(corrected polar), n> for corrected centroids of radar i."""
    idx = np.full(len(rng), i)
    meas_r = rng * (1.0 + biases.range_gain[i]) + biases.range_m[i]
    meas_az = np.mod(az + biases.azimuth_deg[i], 360.0)
    x1, y1, z1 = network.frames.polar_to_ecef(idx, meas_r, meas_az, h)
    x0, y0, z0 = network.frames.polar_to_ecef(idx, rng, az, h)
    return (x1 - x0) * nvec[:, 0] + (y1 - y0) * nvec[:, 1] + (z1 - z0) * nvec[:, 2]


def pair_field(con, run_id: int, network: Network, biases: Biases, corrected: set[str]) -> dict | None:
    """Observed (raw), predicted and residual cross-track offsets of the busiest radar pair."""
    top = rows(con, "top_pair", run_id=run_id)
    if not top:
        return None
    a, b = top[0]["radar_a"], top[0]["radar_b"]
    f = columns(con, "pair_offsets", run_id=run_id, radar_a=a, radar_b=b)
    fids = f["fragment_id"].astype(np.int64)
    p = columns(con, "fragment_plots", run_id=run_id, fragment_ids=[int(x) for x in fids], radars=[a, b])
    index = network.index()
    ia, ib = index[a], index[b]
    idx = np.array([index[r] for r in p["radar_id"]], dtype=np.int64)
    e, n = _enu(network, None, idx, p)
    slot = np.searchsorted(fids, p["fragment_id"].astype(np.int64))
    F = len(fids)

    def centroid(i):
        m = idx == i
        cnt = np.bincount(slot[m], minlength=F).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (np.bincount(slot[m], weights=e[m], minlength=F) / cnt,
                    np.bincount(slot[m], weights=n[m], minlength=F) / cnt)

    ea, na = centroid(ia)
    eb, nb = centroid(ib)
    d_raw = (na - nb) * f["normal_north"] + (ea - eb) * f["normal_east"]
    east, north, _ = geodesy.enu_basis(f["centre_lat_deg"], f["centre_lon_deg"])
    nvec = f["normal_east"][:, None] * east + f["normal_north"][:, None] * north
    d_pred = (_shift_along_normal(network, biases, ia, f["range_a_m"], f["azimuth_a_deg"], f["h_a_m"], nvec)
              - _shift_along_normal(network, biases, ib, f["range_b_m"], f["azimuth_b_deg"], f["h_b_m"], nvec))
    return {"radar_a": a, "radar_b": b, "n_fragments": F,
            "corrected": [r for r in (a, b) if r in corrected],
            "centre_lat_deg": f["centre_lat_deg"], "centre_lon_deg": f["centre_lon_deg"],
            "normal_north": f["normal_north"], "normal_east": f["normal_east"],
            "d_raw_m": d_raw, "d_pred_m": d_pred, "residual_m": f["residual_m"], "d_var_m2": f["d_var_m2"]}


def gather(con, run_id: int) -> ReportData:
    """Everything the report shows for run ``run_id`` (which must exist and have succeeded)."""
    run = rows(con, "run", run_id=run_id)[0]
    settings = json.loads(run["settings_json"] or "{}")
    inputs = json.loads(run["input_files_json"] or "[]")
    sites = [Site(*r.values()) for r in rows(con, "sites")]
    radars = rows(con, "radars", run_id=run_id)
    data = ReportData(
        run_id=run_id, run=run, settings=settings, input_files=inputs,
        ingested=[] if inputs else rows(con, "ingested_files"),
        span=rows(con, "time_span", run_id=run_id)[0],
        iterations=rows(con, "iterations", run_id=run_id),
        rejections=rows(con, "rejections", run_id=run_id),
        radars=radars,
        pair_times=rows(con, "pair_time_offsets", run_id=run_id),
        alerts=rows(con, "alerts", run_id=run_id),
        sites=sites,
        coverage_m={r["radar_id"]: r["radius_m"] for r in rows(con, "coverage", run_id=run_id)},
        centres=columns(con, "fragment_centres", run_id=run_id),
        history=rows(con, "history", run_id=run_id),
        height_model=rows(con, "height_model", run_id=run_id),
        adsb_residuals=rows(con, "adsb_residuals", run_id=run_id),
    )
    # Place plots as the run did: its final (possibly estimated) measurement model, else its
    # settings (runs from before refraction was modelled lack the keys).
    settings = {**settings, **{r["parameter"]: r["value"] for r in data.height_model if r["value"] is not None}}
    heights.register_sql(con, HeightModel(
        qnh_hpa=float(settings.get("qnh_hpa", 1013.25)),
        isa_deviation_k=float(settings.get("isa_deviation_k", 0.0)),
        geoid_offset_m=float(settings.get("geoid_offset_m", 0.0))))
    n0 = float(settings.get("refractivity_n0", 0.0) or 0.0)
    network = Network(sites, refraction=Refraction(
        n0, float(settings.get("refractivity_scale_height_m", 7350.0))) if n0 > 0 else None)
    known = network.index()
    if all(r["radar_id"] in known for r in radars):
        biases, corrected = _biases(network, radars)
        data.samples = sample_tracks(con, run_id, network, biases, corrected)
        data.pair = pair_field(con, run_id, network, biases, corrected)
    res = columns(con, "residuals", run_id=run_id)
    with np.errstate(invalid="ignore", divide="ignore"):
        data.residual_norm = res["residual_m"] / np.sqrt(res["d_var_m2"])
    data.residual_m = res["residual_m"]
    return data
