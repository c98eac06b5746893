"""Alignment stage (method stages 1-2): fragments and their PCA alignment.

Entry point: :func:`align`.  Data flow:

1. ``sql/estimate/align/groups.sql`` cuts every aircraft's plots into fixed windows of
   ``fragment_s`` and keeps, per window, the radars with enough plots, when
   at least ``min_radars`` of them have (one aggregate pass, DuckDB).
2. ``sql/estimate/align/plots.sql`` streams those plots as Arrow batches; each batch is
   corrected by the current biases, placed in ECEF on WGS84, and reduced with
   ``np.bincount`` into per-(fragment, radar) sums.  No per-row or
   per-fragment Python loop: memory is bounded by the batch size.
3. From the sums: each fragment's east-north-up frame at the mean point of its
   plots, each radar's centroid and 2x2 covariance in that frame, each radar's
   own line (straightness gate), the pooled covariance of the radar-centred
   plots, the heading ``A = 0.5*atan2(2 s_ne, s_nn - s_ee)`` (clockwise from
   north), the normal ``n = (sin A, -cos A)`` in (north, east) and every
   radar's cross-track coordinate ``y = <c, n>``, so ``D_ij = y_i - y_j``.

The stage runs on plots corrected by any set of biases without rewriting the
stored plots, and on any time slice.
"""
from __future__ import annotations

import datetime as dt
import queue
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import duckdb
import numpy as np

from pipeline import geodesy
from pipeline.estimate import noise
from pipeline.store import sqlfiles
from pipeline.estimate.model import Biases, Network, corrected_ecef
from pipeline.settings import RunSettings

FAR_PAST = dt.datetime(1, 1, 1)
FAR_FUTURE = dt.datetime(9999, 12, 31)


# Reasons by code (0: used); kept as small integers in the hot path.
GROUP_REASONS = (None, "not straight", "too few plots after correction", "fragment not used",
                 "radar not estimable")
FRAGMENT_REASONS = (None, "not straight (turn or manoeuvre)", "fewer than 2 straight radars")


@dataclass
class Alignment:
    """Per-group (G = fragment x radar) and per-fragment (F) results, numpy arrays."""

    # groups
    g_fid: np.ndarray          # (G,) fragment index
    g_radar: np.ndarray        # (G,) radar index
    g_n: np.ndarray            # (G,) plots
    g_ecef: np.ndarray         # (G, 3) centroid of corrected plots, ECEF m
    g_en: np.ndarray           # (G, 2) centroid in the fragment frame (east, north), m
    g_cov: np.ndarray          # (G, 2, 2) covariance (east, north), population, m^2
    g_own_var: np.ndarray      # (G,) variance about the radar's own line, m^2
    g_expected_var: np.ndarray  # (G,) what the noise model predicts for it, m^2
    g_used: np.ndarray         # (G,) bool: passes the gate in a used fragment
    g_reason_code: np.ndarray  # (G,) int8 index into GROUP_REASONS: why not used
    g_y: np.ndarray            # (G,) cross-track coordinate <c, n>, m
    g_sigma_y: np.ndarray      # (G,) its modelled standard deviation, m
    g_var_along: np.ndarray    # (G,) modelled per-plot error variance along the track, m^2
    g_polar: np.ndarray        # (G, 3) centroid's (range_m, azimuth_deg, h_m) from its radar
    # fragments
    f_aircraft: np.ndarray     # (F,) object
    f_t_min: np.ndarray        # (F,) datetime64[us]
    f_t_max: np.ndarray
    f_centre: np.ndarray       # (F, 3) lat_deg, lon_deg, h_m
    f_basis: np.ndarray        # (F, 3, 3) rows: east, north, up unit vectors (ECEF)
    f_heading_deg: np.ndarray  # (F,) [0, 180)
    f_normal_en: np.ndarray    # (F, 2) (east, north) components of n
    f_cross_rms: np.ndarray    # (F,) m
    f_length: np.ndarray       # (F,) m
    f_n_radars: np.ndarray     # (F,)
    f_n_used: np.ndarray       # (F,)
    f_n_plots: np.ndarray      # (F,)
    f_used: np.ndarray         # (F,) bool
    f_reason_code: np.ndarray  # (F,) int8 index into FRAGMENT_REASONS
    noise_model: noise.NoiseModel
    n_plots: int

    @property
    def g_reason(self) -> np.ndarray:
        """(G,) object: why each group is not used (None when used)."""
        return np.array(GROUP_REASONS, dtype=object)[self.g_reason_code]

    @property
    def f_reason(self) -> np.ndarray:
        """(F,) object: why each fragment is not used (None when used)."""
        return np.array(FRAGMENT_REASONS, dtype=object)[self.f_reason_code]

    @property
    def n_groups(self) -> int:
        return len(self.g_fid)

    @property
    def n_fragments(self) -> int:
        return len(self.f_aircraft)

    def normal_ecef(self) -> np.ndarray:
        """(F, 3) the fragment normal as an ECEF unit vector."""
        b = self.f_basis
        return self.f_normal_en[:, :1] * b[:, 0, :] + self.f_normal_en[:, 1:] * b[:, 1, :]

    def direction_en(self) -> np.ndarray:
        """(F, 2) (east, north) of the along-track direction d = (sin A, cos A)."""
        a = np.radians(self.f_heading_deg)
        return np.stack([np.sin(a), np.cos(a)], axis=-1)


def window(settings: RunSettings) -> dict:
    """The run's time slice as bound parameters $t_from, $t_to (open ends made finite)."""
    return {"t_from": settings.time_from or FAR_PAST, "t_to": settings.time_to or FAR_FUTURE}


def _bind(settings: RunSettings) -> dict:
    return {"fragment_us": int(round(settings.fragment_s * 1e6)), **window(settings)}


def form_groups(con: duckdb.DuckDBPyConnection, settings: RunSettings) -> None:
    """Create the temp table frag_groups for the settings' slice."""
    params = _bind(settings)
    params.update(min_plots=settings.min_plots_per_radar, min_radars=settings.min_radars)
    con.execute(sqlfiles.load("estimate/align/groups"), params)


def _group_table(con, network: Network):
    """Numeric per-group columns of frag_groups (gid order) and the radar index of each."""
    cols = con.execute(sqlfiles.load("estimate/align/group_table"), {"radars": network.radar_ids}).fetchnumpy()
    return cols, cols["radar_idx"].astype(np.int32)


def _fragment_table(con):
    """Per-fragment aircraft_id, first and last plot time (fid order)."""
    return con.sql(sqlfiles.load("estimate/align/fragment_table")).fetchnumpy()


def stream_plots(con, settings: RunSettings):
    """Arrays (gid, range_m, azimuth_deg, height_m, time_s) per Arrow batch of frag_groups' plots.

    A background thread pulls the next batch from DuckDB (which releases the
    GIL while it scans and joins) while the caller computes on this one.
    """
    reader = con.sql(sqlfiles.load("estimate/align/plots"), params=_bind(settings)).to_arrow_reader(settings.batch_rows)
    batches: queue.Queue = queue.Queue(maxsize=2)
    stop = threading.Event()

    def produce():
        try:
            for batch in reader:
                while not stop.is_set():
                    try:
                        batches.put(batch, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            batches.put(None)
        except BaseException as exc:      # handed to the consumer, raised there
            batches.put(exc)

    worker = threading.Thread(target=produce, name="radalign-plots", daemon=True)
    worker.start()
    try:
        while True:
            item = batches.get()
            if item is None:
                break
            if isinstance(item, BaseException):
                raise item
            yield tuple(item.column(i).to_numpy() for i in range(item.num_columns))
    finally:
        stop.set()
        worker.join()


COMPUTE_THREADS = 2


def _accumulate(con, settings, network, biases, g_radar, n_groups, progress=None):
    """Per-group sums of corrected ECEF relative to the group's radar site, and counts.

    Site-relative components (at most the coverage radius) keep the second
    moments exact to ~1e-4 m^2.  Batches are reduced by a small pool of
    threads: numpy releases the GIL in its array loops, so the geometry of
    two batches runs on two cores while DuckDB's scan thread feeds them.
    Each thread adds into its own accumulator; they are summed at the end
    (sums of the same plots in another order differ only in the last bits).
    Plots stream in time order and gids are numbered window-major, so a
    batch touches a narrow gid range: the sums are made over that range only.
    """
    accumulators = []
    lock = threading.Lock()
    local = threading.local()

    def reduce_batch(gid, rng, az, alt, _time_s):
        acc = getattr(local, "acc", None)
        if acc is None:
            acc = local.acc = np.zeros((10, n_groups))
            with lock:
                accumulators.append(acc)
        idx = g_radar[gid]
        x, y, z = corrected_ecef(network, biases, idx, rng, az, alt, relative=True)
        # A correction can leave a plot geometrically impossible (range shorter
        # than the height difference): it drops out of its group.
        ok = np.isfinite(x)
        if not ok.all():
            gid, x, y, z = gid[ok], x[ok], y[ok], z[ok]
        if gid.size == 0:
            return
        lo, hi = int(gid.min()), int(gid.max()) + 1
        g = gid - lo
        part = acc[:, lo:hi]
        for k, w in enumerate((x, y, z, x * x, y * y, z * z, x * y, x * z, y * z)):
            part[k] += np.bincount(g, weights=w, minlength=hi - lo)
        part[9] += np.bincount(g, minlength=hi - lo)

    pending: list[Future] = []
    with ThreadPoolExecutor(max_workers=COMPUTE_THREADS, thread_name_prefix="radalign-align") as pool:
        for batch in stream_plots(con, settings):
            if progress is not None:
                progress(len(batch[0]))
            pending.append(pool.submit(reduce_batch, *batch))
            # Bounded: at most one batch waiting per thread, so memory stays flat.
            while len(pending) > COMPUTE_THREADS:
                pending.pop(0).result()
        for f in pending:
            f.result()
    sums = np.zeros((10, n_groups))
    for acc in accumulators:
        sums += acc
    return sums


def align(con: duckdb.DuckDBPyConnection, network: Network, biases: Biases,
          settings: RunSettings, noise_model: noise.NoiseModel | None = None,
          progress: Callable[[int], None] | None = None,
          excluded_radars: np.ndarray | None = None) -> Alignment:
    """Align the fragments of frag_groups for plots corrected by ``biases``.

    ``noise_model`` (per-radar range and azimuth noise) drives the
    straightness gate and the weights; when None it is estimated from the
    data, starting from the settings' nominal noise.  ``progress(n)`` is
    called with the number of plots of each batch processed.
    ``excluded_radars`` (bool per radar): radars whose biases are not
    estimable; their plots, not corrected, are kept out of the fragments'
    lines (a radar with an uncorrected 5 deg bias would turn them).
    """
    cols, g_radar = _group_table(con, network)
    G = len(g_radar)
    g_fid = cols["fid"].astype(np.int64)
    F = int(g_fid.max()) + 1 if G else 0
    ref = network.frames.ecef[g_radar] if G else np.zeros((0, 3))
    s = _accumulate(con, settings, network, biases, g_radar, G, progress)
    g_n = s[9].astype(np.int64)
    n = np.maximum(g_n, 1).astype(float)
    mean_rel = s[0:3].T / n[:, None]
    g_ecef = ref + mean_rel
    # Covariance in ECEF (population), from sums about the group's radar site.
    m = mean_rel
    cxx = s[3] / n - m[:, 0] ** 2
    cyy = s[4] / n - m[:, 1] ** 2
    czz = s[5] / n - m[:, 2] ** 2
    cxy = s[6] / n - m[:, 0] * m[:, 1]
    cxz = s[7] / n - m[:, 0] * m[:, 2]
    cyz = s[8] / n - m[:, 1] * m[:, 2]
    cov3 = np.stack([np.stack([cxx, cxy, cxz], -1), np.stack([cxy, cyy, cyz], -1),
                     np.stack([cxz, cyz, czz], -1)], -2)

    # Fragment frame: ENU at the mean point of all its plots.
    f_n_plots = np.bincount(g_fid, weights=g_n, minlength=F)
    f_ecef = np.stack([np.bincount(g_fid, weights=g_ecef[:, k] * g_n, minlength=F) for k in range(3)], -1) \
        / np.maximum(f_n_plots, 1)[:, None]
    f_lat, f_lon, f_h = geodesy.ecef_to_geodetic(f_ecef[:, 0], f_ecef[:, 1], f_ecef[:, 2])
    east, north, up = geodesy.enu_basis(f_lat, f_lon)
    basis = np.stack([east, north, up], axis=1)            # (F, 3, 3)
    B2 = basis[:, :2, :]                                   # (F, 2, 3): east, north rows
    Bg = B2[g_fid]
    g_en = np.einsum("gij,gj->gi", Bg, g_ecef - f_ecef[g_fid])
    g_cov = np.einsum("gij,gjk,glk->gil", Bg, cov3, Bg)    # (G, 2, 2) east-north

    # Each radar's own line: smallest eigenvalue and its eigenvector.
    a, b, c = g_cov[:, 0, 0], g_cov[:, 0, 1], g_cov[:, 1, 1]
    half_tr = 0.5 * (a + c)
    rad = np.sqrt(np.maximum(0.25 * (a - c) ** 2 + b * b, 0.0))
    own_var = np.maximum(half_tr - rad, 0.0)
    theta = 0.5 * np.arctan2(2.0 * b, a - c)               # major axis angle from east
    own_normal = np.stack([-np.sin(theta), np.cos(theta)], -1)

    # Radial direction from the radar to the centroid, in the fragment frame.
    site_en = np.einsum("gij,gj->gi", Bg, network.frames.ecef[g_radar] - f_ecef[g_fid])
    radial = g_en - site_en
    ground = np.linalg.norm(radial, axis=1)
    radial = radial / np.maximum(ground, 1.0)[:, None]
    g_polar = np.stack(_polar_of(network, g_radar, g_ecef), -1) if G else np.zeros((0, 3))
    slant = g_polar[:, 0]

    dof = np.maximum(g_n - 2, 1)
    enough = g_n >= settings.min_plots_per_radar
    if noise_model is None:
        f = enough
        noise_model = noise.fit(g_radar[f], (own_var * g_n / dof)[f], own_normal[f], radial[f], slant[f],
                                len(network), settings, dof[f])
    exp_own = noise_model.variance_along(g_radar, own_normal, radial, slant)
    # Straightness gate: chi-square test of the own-line RMS against the noise model.
    crit = noise.chi2_ratio(settings.straightness_p, dof)
    straight = (own_var * g_n / dof <= crit * exp_own) & enough
    passes_gate = straight
    out = excluded_radars[g_radar] if excluded_radars is not None else np.zeros(G, dtype=bool)
    straight = passes_gate & ~out

    f_n_radars = np.bincount(g_fid, minlength=F)
    f_n_used = np.bincount(g_fid, weights=straight, minlength=F).astype(np.int64)
    f_used = f_n_used >= settings.min_radars
    f_reason_code = np.where(f_used, 0, np.where(f_n_used == 0, 1, 2)).astype(np.int8)
    g_used = straight & f_used[g_fid]
    g_reason_code = np.where(straight, np.where(g_used, 0, 3),
                             np.where(out & passes_gate, 4, np.where(enough, 1, 2))).astype(np.int8)

    # Pooled covariance of the radar-centred plots (used groups only).
    w = np.where(g_used, g_n, 0).astype(float)
    wsum = np.maximum(np.bincount(g_fid, weights=w, minlength=F), 1e-300)
    s_ee = np.bincount(g_fid, weights=w * g_cov[:, 0, 0], minlength=F) / wsum
    s_nn = np.bincount(g_fid, weights=w * g_cov[:, 1, 1], minlength=F) / wsum
    s_ne = np.bincount(g_fid, weights=w * g_cov[:, 0, 1], minlength=F) / wsum
    # Heading of the line in [0, pi): the normal follows the reported heading, so the
    # sign of D is defined by it (n = (sin A, -cos A) in (north, east)).
    heading = np.mod(0.5 * np.arctan2(2.0 * s_ne, s_nn - s_ee), np.pi)
    normal_en = np.stack([-np.cos(heading), np.sin(heading)], -1)   # (east, north)
    direction_en = np.stack([np.sin(heading), np.cos(heading)], -1)
    s_aa = (direction_en[:, 0] ** 2 * s_ee + direction_en[:, 1] ** 2 * s_nn
            + 2 * direction_en[:, 0] * direction_en[:, 1] * s_ne)
    s_cc = (normal_en[:, 0] ** 2 * s_ee + normal_en[:, 1] ** 2 * s_nn
            + 2 * normal_en[:, 0] * normal_en[:, 1] * s_ne)

    nf = normal_en[g_fid]
    g_y = np.einsum("gi,gi->g", g_en, nf)
    # Variance of y: the centroid's noise across the line, plus the heading's
    # uncertainty times the centroid's along-track distance from the pooled centre.
    exp_cross = noise_model.variance_along(g_radar, nf, radial, slant)
    exp_along = noise_model.variance_along(g_radar, direction_en[g_fid], radial, slant)
    c_bar = np.stack([np.bincount(g_fid, weights=w * g_en[:, k], minlength=F) for k in range(2)], -1) \
        / wsum[:, None]
    along = np.einsum("gi,gi->g", g_en - c_bar[g_fid], direction_en[g_fid])
    var_perp_f = np.bincount(g_fid, weights=w * exp_cross, minlength=F) / wsum
    var_heading = var_perp_f / (wsum * np.maximum(s_aa, 1.0))
    g_sigma_y = np.sqrt(exp_cross / np.maximum(g_n, 1) + along ** 2 * var_heading[g_fid])

    frags = _fragment_table(con)
    f_aircraft = np.asarray(frags["aircraft_id"], dtype=object)
    f_t_min = np.asarray(frags["t_min"]).astype("datetime64[us]")
    f_t_max = np.asarray(frags["t_max"]).astype("datetime64[us]")

    return Alignment(
        g_fid=g_fid, g_radar=g_radar, g_n=g_n, g_ecef=g_ecef, g_en=g_en,
        g_cov=g_cov, g_own_var=own_var, g_expected_var=exp_own, g_used=g_used, g_reason_code=g_reason_code,
        g_y=g_y, g_sigma_y=g_sigma_y, g_var_along=exp_along, g_polar=g_polar,
        f_aircraft=f_aircraft, f_t_min=f_t_min, f_t_max=f_t_max,
        f_centre=np.stack([f_lat, f_lon, f_h], -1), f_basis=basis,
        f_heading_deg=np.degrees(heading), f_normal_en=normal_en,
        f_cross_rms=np.sqrt(np.maximum(s_cc, 0.0)), f_length=np.sqrt(12.0 * np.maximum(s_aa, 0.0)),
        f_n_radars=f_n_radars, f_n_used=f_n_used, f_n_plots=f_n_plots.astype(np.int64),
        f_used=f_used, f_reason_code=f_reason_code, noise_model=noise_model, n_plots=int(g_n.sum()),
    )


def _polar_of(network: Network, idx, ecef):
    """(range_m, azimuth_deg, h_m) of ECEF points as seen by radars ``idx``."""
    o = network.frames.ecef[idx]
    d = ecef - o
    e, n, u = network.frames.east[idx], network.frames.north[idx], network.frames.up[idx]
    de = np.einsum("gi,gi->g", d, e)
    dn = np.einsum("gi,gi->g", d, n)
    rng = np.linalg.norm(d, axis=1)
    az = np.mod(np.degrees(np.arctan2(de, dn)), 360.0)
    h = geodesy.ellipsoid_height(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    return rng, az, h


def pairs(al: Alignment):
    """All radar pairs (i < j in radar order) of the used groups of every used fragment.

    Returns (fid, group_a, group_b) index arrays; ``D = y_a - y_b``.
    """
    used = np.flatnonzero(al.g_used)
    if used.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    order = used[np.lexsort((al.g_radar[used], al.g_fid[used]))]
    fid = al.g_fid[order]
    starts = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
    counts = np.diff(np.r_[starts, len(order)])
    out_f, out_a, out_b = [], [], []
    for m in np.unique(counts):
        if m < 2:
            continue
        st = starts[counts == m]
        mat = order[st[:, None] + np.arange(m)[None, :]]   # (F_m, m) group indices
        ia, ib = np.triu_indices(m, 1)
        out_a.append(mat[:, ia].ravel())
        out_b.append(mat[:, ib].ravel())
        out_f.append(np.repeat(fid[st], len(ia)))
    return np.concatenate(out_f), np.concatenate(out_a), np.concatenate(out_b)


def along_track_points(con, network: Network, biases: Biases, al: Alignment, settings: RunSettings):
    """Per plot of every used group: (fid, radar, time_s, along_m), for clock offsets.

    ``along_m`` is the corrected plot's position along the fragment's mean
    line, from its centre, in the fragment frame; ``time_s`` is the plot's
    time stamp minus the start of its fragment (small numbers keep the line
    fits of the clock stage well conditioned).
    """
    t_start = al.f_t_min.astype("datetime64[us]").astype(np.int64) * 1e-6
    d_en = al.direction_en()
    basis = al.f_basis
    centre_ecef = np.stack(geodesy.geodetic_to_ecef(al.f_centre[:, 0], al.f_centre[:, 1], al.f_centre[:, 2]), -1)
    # Along-track unit vector in ECEF, per fragment.
    d_ecef = d_en[:, :1] * basis[:, 0, :] + d_en[:, 1:] * basis[:, 1, :]
    out = {"fid": [], "radar": [], "time_s": [], "along_m": []}
    for gid, rng, az, alt, t_s in stream_plots(con, settings):
        keep = al.g_used[gid]
        gid, t_s, rng, az, alt = gid[keep], t_s[keep], rng[keep], az[keep], alt[keep]
        idx = al.g_radar[gid]
        fid = al.g_fid[gid]
        x, y, z = corrected_ecef(network, biases, idx, rng, az, alt)
        c = centre_ecef[fid]
        dv = d_ecef[fid]
        along = (x - c[:, 0]) * dv[:, 0] + (y - c[:, 1]) * dv[:, 1] + (z - c[:, 2]) * dv[:, 2]
        out["fid"].append(fid.astype(np.int32))
        out["radar"].append(idx.astype(np.int16))
        out["time_s"].append(t_s - t_start[fid])
        out["along_m"].append(along)
    return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in out.items()}
