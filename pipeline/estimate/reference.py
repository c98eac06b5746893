"""ADS-B as the run's reference (``--reference adsb``): bias and clock anchors per radar.

Entry point: :func:`adsb_anchors`.  Each radar's plots are matched in DuckDB
(``sql/estimate/reference/matches.sql``, ASOF joins) to the same aircraft's
quality-gated ADS-B reports on both sides of the plot's time; the track is
interpolated linearly (in ECEF) to the plot's time stamp and seen from the
radar exactly (WGS84, :mod:`pipeline.geodesy`; slant range with the run's
refraction).  A plot stamped ``t`` by a radar whose clock is ``offset_s``
ahead of GNSS time is where the aircraft was at GNSS ``t - offset_s``; an
aircraft whose ADS-B reports are ``latency_s`` late (time of applicability
later than the position's) shows its track shifted by the same.  So, per
plot of radar ``r`` and aircraft ``a`` (predicted from ADS-B at ``t``):

    range_meas - range_pred     = b_r + g_r * range_pred - (offset_r - latency_a) * d(range_pred)/dt
                                  + transponder_a
    azimuth_meas - azimuth_pred = b_az_r                 - (offset_r - latency_a) * d(azimuth_pred)/dt

solved jointly over all radars (every radar's biases and absolute clock
offset; every aircraft's latency with a prior ``N(0, adsb_latency_sigma_s^2)``:
the latencies' mean is indistinguishable from a common clock offset, so that
prior is what makes the offsets absolute; every aircraft's transponder
reply-delay error, a range offset common to the radars that see it, with a
prior ``N(0, adsb_transponder_sigma_m^2)``: their mean is a common range
bias), weighted by each radar's own
noise, Huber-reweighted against outliers.  Standard errors are clustered by
aircraft (an aircraft's ADS-B errors and transponder delay are common to its
plots); bias anchors are marginal over the clock offset (their block of the
joint covariance).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pipeline import geodesy
from pipeline.errors import InputError
from pipeline.estimate import align as align_mod
from pipeline.estimate.anchors import Anchors, BiasAnchor, ClockAnchor
from pipeline.estimate.solve_normal import sandwich
from pipeline.store import sqlfiles

HUBER_K = 2.5               # Huber threshold, robust standard deviations
IRLS_ITERATIONS = 6
RATE_STEP_S = 0.5           # half-width of the central difference giving d(polar)/dt
RATE_BASE_S = 5.0           # the velocity is the track's difference over >= 2 x this (SQL $rate_us)
MIN_SCALE = (1.0, 1e-4)     # floors of the robust noise scales: range m, azimuth deg


@dataclass
class Matches:
    """Plots matched to ADS-B, with the track predicted at their time stamps (radar index order)."""

    radar: np.ndarray           # (M,) radar index
    aircraft: np.ndarray        # (M,) aircraft index into ``aircraft_ids``
    aircraft_ids: np.ndarray    # (A,) ICAO addresses
    range_m: np.ndarray         # measured slant range, m
    azimuth_deg: np.ndarray     # measured azimuth, deg
    range_pred_m: np.ndarray    # slant range of the ADS-B position at the plot's time stamp, m
    azimuth_pred_deg: np.ndarray
    range_rate_m_s: np.ndarray  # d(range_pred)/dt, m/s
    azimuth_rate_deg_s: np.ndarray
    along_en: np.ndarray        # (M, 2) horizontal unit velocity, east/north of the radar
    ground_ratio: np.ndarray    # horizontal / slant distance (slant range residual -> ground)

    def __len__(self) -> int:
        return len(self.radar)


def _wrap180(a_deg):
    return (np.asarray(a_deg) + 180.0) % 360.0 - 180.0


def _polar(network, idx, x, y, z):
    """Slant range (m, with the run's refraction) and azimuth (deg) of ECEF points from radars ``idx``."""
    f = network.frames
    east, north, up = geodesy.ecef_to_enu(x, y, z, f.lat_deg[idx], f.lon_deg[idx], f.h_m[idx])
    chord = np.sqrt(east * east + north * north + up * up)
    az = np.mod(np.degrees(np.arctan2(east, north)), 360.0)
    if network.refraction is not None:
        _, _, h = geodesy.ecef_to_geodetic(x, y, z)
        chord = network.refraction.slant_m(f, idx, chord, az, h)
    return chord, az, east, north


def load_matches(con, network, settings) -> Matches:
    """The run's plots matched to quality-gated ADS-B (see the module docstring)."""
    params = {**align_mod.window(settings), "radars": network.radar_ids, "min_nacp": settings.adsb_min_nacp,
              "max_gap_us": int(round(settings.adsb_max_gap_s * 1e6)), "rate_us": int(RATE_BASE_S * 1e6)}
    c = con.execute(sqlfiles.load("estimate/reference/matches"), params).fetchnumpy()
    index = network.index()
    radar = np.array([index[r] for r in c["radar_id"]], dtype=np.int64)
    ids, aircraft = np.unique(np.asarray(c["aircraft_key"], dtype=object), return_inverse=True)
    t, t0, t1 = (np.asarray(c[k], dtype=float) for k in ("time_s", "t0_s", "t1_s"))
    p0 = np.stack(geodesy.geodetic_to_ecef(c["lat0_deg"], c["lon0_deg"], c["h0_m"]), axis=-1)
    p1 = np.stack(geodesy.geodetic_to_ecef(c["lat1_deg"], c["lon1_deg"], c["h1_m"]), axis=-1)
    pos = p0 + (p1 - p0) * ((t - t0) / (t1 - t0))[:, None]
    pe = np.stack(geodesy.geodetic_to_ecef(c["late_deg"], c["lone_deg"], c["he_m"]), axis=-1)
    pl = np.stack(geodesy.geodetic_to_ecef(c["latl_deg"], c["lonl_deg"], c["hl_m"]), axis=-1)
    vel = (pl - pe) / (np.asarray(c["tl_s"], float) - np.asarray(c["te_s"], float))[:, None]
    rng, az, east, north = _polar(network, radar, *pos.T)
    ahead, behind = pos + vel * RATE_STEP_S, pos - vel * RATE_STEP_S
    r_a, az_a, e_a, n_a = _polar(network, radar, *ahead.T)
    r_b, az_b, e_b, n_b = _polar(network, radar, *behind.T)
    ve, vn = e_a - e_b, n_a - n_b
    speed = np.hypot(ve, vn)
    along = np.stack([ve, vn], axis=-1) / np.where(speed > 0, speed, 1.0)[:, None]
    ground = np.hypot(east, north)
    return Matches(radar, aircraft.astype(np.int64), ids, np.asarray(c["range_m"], float),
                   np.asarray(c["azimuth_deg"], float), rng, az, (r_a - r_b) / (2 * RATE_STEP_S),
                   _wrap180(az_a - az_b) / (2 * RATE_STEP_S), along, ground / np.maximum(rng, 1.0))


@dataclass
class ReferenceFit:
    """The joint ADS-B fit: per radar total biases and absolute clock offset, with covariances."""

    radars: np.ndarray          # (Q,) radar indices fitted
    k: int                      # bias parameters per radar (2, or 3 with range gain)
    params: np.ndarray          # (Q, k + 1): azimuth_deg, range_m[, range_gain], offset_s
    cov: np.ndarray             # (Q, k + 1, k + 1)
    n_plots: np.ndarray         # (Q,)
    n_aircraft: np.ndarray      # (Q,)
    latency_s: np.ndarray       # (A,) per aircraft
    transponder_range_m: np.ndarray   # (A,) per aircraft: its reply-delay error as a range offset, m


def _design(m: Matches, sel, col_of_radar, k, n_aircraft, P):
    """Sparse Jacobian of the range rows then the azimuth rows of plots ``sel``."""
    n = len(sel)
    base = col_of_radar[m.radar[sel]] * (k + 1)
    lat_col = col_of_radar.max() * (k + 1) + (k + 1) + m.aircraft[sel]
    rows = np.arange(n)
    rr, ra = m.range_rate_m_s[sel], m.azimuth_rate_deg_s[sel]
    r_cols = [base + 1, base + k, lat_col, lat_col + n_aircraft]
    r_vals = [np.ones(n), -rr, rr, np.ones(n)]
    if k == 3:
        r_cols.append(base + 2)
        r_vals.append(m.range_pred_m[sel])
    a_cols = [base, base + k, lat_col]
    a_vals = [np.ones(n), -ra, ra]
    J_r = sp.csr_matrix((np.concatenate(r_vals), (np.tile(rows, len(r_cols)), np.concatenate(r_cols))),
                        shape=(n, P))
    J_a = sp.csr_matrix((np.concatenate(a_vals), (np.tile(rows, len(a_cols)), np.concatenate(a_cols))),
                        shape=(n, P))
    return sp.vstack([J_r, J_a]).tocsr()


def _robust_scale(e, group, n_groups, floor):
    """Per group 1.4826 * MAD of ``e`` (floored)."""
    out = np.full(n_groups, floor)
    for g in np.unique(group):
        x = e[group == g]
        out[g] = max(1.4826 * np.median(np.abs(x - np.median(x))), floor)
    return out


def fit_reference(m: Matches, n_radars: int, settings) -> ReferenceFit | None:
    """Jointly fit every radar with enough ADS-B matches (None when no radar has)."""
    k = 3 if settings.estimate_range_gain else 2
    counts = np.bincount(m.radar, minlength=n_radars)
    n_ac = np.array([len(np.unique(m.aircraft[m.radar == r])) for r in range(n_radars)])
    radars = np.flatnonzero((counts >= settings.adsb_min_plots) & (n_ac >= settings.adsb_min_aircraft))
    if not len(radars):
        return None
    sel = np.flatnonzero(np.isin(m.radar, radars))
    col_of_radar = np.full(n_radars, -1)
    col_of_radar[radars] = np.arange(len(radars))
    Q, A, n = len(radars), len(m.aircraft_ids), len(sel)
    P = Q * (k + 1) + 2 * A      # radars' parameters, then latencies, then transponder range offsets
    J = _design(m, sel, col_of_radar, k, A, P)
    y = np.concatenate([m.range_m[sel] - m.range_pred_m[sel], _wrap180(m.azimuth_deg[sel] - m.azimuth_pred_deg[sel])])
    ridx = np.concatenate([m.radar[sel], m.radar[sel]])
    comp = np.repeat([0, 1], n)
    cluster = np.concatenate([m.aircraft[sel], m.aircraft[sel]])
    # Start: each radar's medians as its biases; noise from the spread about them.
    x = np.zeros(P)
    for q, r in enumerate(radars):
        on = m.radar[sel] == r
        x[q * (k + 1)] = np.median(y[n:][on])
        x[q * (k + 1) + 1] = np.median(y[:n][on])
    # A zero sd: no latency in the model (its columns pinned at zero by a stiff prior).
    prior_w = np.r_[np.full(A, 1.0 / max(settings.adsb_latency_sigma_s, 1e-6) ** 2),
                    np.full(A, 1.0 / max(settings.adsb_transponder_sigma_m, 1e-3) ** 2)]
    lat0 = Q * (k + 1)
    prior = sp.diags(np.r_[np.zeros(lat0), prior_w])
    w = np.ones(2 * n)
    for _ in range(IRLS_ITERATIONS):
        e = y - J @ x
        scale = np.empty(2 * n)
        for c_ in (0, 1):
            on = comp == c_
            s = _robust_scale(e[on], ridx[on], n_radars, MIN_SCALE[c_])
            scale[on] = s[ridx[on]]
        z = e / scale
        w = np.minimum(1.0, HUBER_K / np.maximum(np.abs(z), 1e-12)) / scale ** 2
        Jw = J.multiply(w[:, None]).tocsr()
        H = (J.T @ Jw + prior).toarray()
        x = np.linalg.solve(H, Jw.T @ y)
    e = y - J @ x
    Hinv = np.linalg.inv(H)
    # Clustered ("sandwich") covariance: one score per aircraft, its prior term included.
    scores = J.multiply((w * e)[:, None]).tocsr()
    agg = sp.csr_matrix((np.ones(2 * n), (cluster, np.arange(2 * n))), shape=(A, 2 * n))
    G = (agg @ scores).toarray()
    G[:, lat0:lat0 + A] -= np.diag(prior_w[:A] * x[lat0:lat0 + A])
    G[:, lat0 + A:] -= np.diag(prior_w[A:] * x[lat0 + A:])
    # Never below the model's own (inverse normal matrix, Huber-weighted) variances.
    cov = sandwich(Hinv, G, floor_cov=Hinv)
    blocks = np.stack([cov[q * (k + 1):(q + 1) * (k + 1), q * (k + 1):(q + 1) * (k + 1)] for q in range(Q)])
    return ReferenceFit(radars, k, x[:lat0].reshape(Q, k + 1), blocks, counts[radars], n_ac[radars],
                        x[lat0:lat0 + A], x[lat0 + A:])


def adsb_anchors(con, network, settings) -> tuple[Anchors, Matches]:
    """Bias and clock anchors of every radar with enough ADS-B matches, and the matches behind them.

    InputError when the window has no ADS-B reports usable as a reference
    (none stored, or none passing the NACp gate); radars with too few matches
    get no anchor (the network alone calibrates them).
    """
    m = load_matches(con, network, settings)
    if not len(m):
        raise InputError("--reference adsb: no plot in the window has ADS-B reports of its aircraft "
                         f"(NACp >= {settings.adsb_min_nacp}, gaps <= {settings.adsb_max_gap_s:g} s): "
                         "ingest ADS-B with `radalign ingest --adsb`, or run with --reference network")
    fit = fit_reference(m, len(network), settings)
    out = Anchors(source="adsb")
    if fit is None:
        return out, m
    k = fit.k
    for q, r in enumerate(fit.radars):
        out.bias.append(BiasAnchor(int(r), fit.params[q, :k].copy(), fit.cov[q, :k, :k].copy(),
                                   int(fit.n_plots[q])))
        out.clock.append(ClockAnchor(int(r), float(fit.params[q, k]), float(np.sqrt(fit.cov[q, k, k])),
                                     int(fit.n_plots[q])))
    return out, m


CLIP_SIGMAS = 5.0           # residual statistics leave out plots beyond this many robust sds


@dataclass
class AdsbResiduals:
    """Per radar: plots matched to ADS-B and their residual RMS before / after correction."""

    radar_ids: list[str]
    n_plots: np.ndarray
    n_aircraft: np.ndarray
    n_outliers: np.ndarray
    before: np.ndarray          # (R, 3): range m, azimuth deg, along-track m (NaN without plots)
    after: np.ndarray


def _residual_components(m: Matches, dr, daz):
    """(range m, azimuth deg, along-track m) residuals; along-track in the horizontal plane."""
    ground = m.range_pred_m * m.ground_ratio
    az = np.radians(m.azimuth_pred_deg)
    radial = dr * m.ground_ratio
    tangential = ground * np.radians(daz)
    east = radial * np.sin(az) + tangential * np.cos(az)
    north = radial * np.cos(az) - tangential * np.sin(az)
    return np.stack([dr, daz, east * m.along_en[:, 0] + north * m.along_en[:, 1]], axis=1)


def _clipped_rms(x):
    """RMS of the rows within CLIP_SIGMAS robust sds of the median in every column; (rms, n clipped)."""
    med = np.median(x, axis=0)
    mad = 1.4826 * np.median(np.abs(x - med), axis=0)
    keep = np.all(np.abs(x - med) <= CLIP_SIGMAS * np.maximum(mad, 1e-12), axis=1)
    return np.sqrt(np.mean(x[keep] ** 2, axis=0)), int((~keep).sum())


def adsb_residuals(m: Matches, network, biases, offset_s) -> AdsbResiduals:
    """Residuals against ADS-B of every radar's matched plots, as measured and corrected.

    Corrected: the run's biases (``biases``) and clock offsets (``offset_s``,
    absolute; NaN counts as 0) removed, to first order in the offset.
    """
    R = len(network)
    dr = m.range_m - m.range_pred_m
    daz = _wrap180(m.azimuth_deg - m.azimuth_pred_deg)
    off = np.nan_to_num(np.asarray(offset_s, float))[m.radar]
    before = _residual_components(m, dr, daz)
    after = _residual_components(
        m, dr - biases.range_m[m.radar] - biases.range_gain[m.radar] * m.range_pred_m + off * m.range_rate_m_s,
        daz - biases.azimuth_deg[m.radar] + off * m.azimuth_rate_deg_s)
    out = AdsbResiduals(network.radar_ids, np.bincount(m.radar, minlength=R), np.zeros(R, np.int64),
                        np.zeros(R, np.int64), np.full((R, 3), np.nan), np.full((R, 3), np.nan))
    for r in range(R):
        on = m.radar == r
        if not on.any():
            continue
        out.n_aircraft[r] = len(np.unique(m.aircraft[on]))
        out.before[r], _ = _clipped_rms(before[on])
        out.after[r], out.n_outliers[r] = _clipped_rms(after[on])
    return out


def residual_table(run_id: int, res: AdsbResiduals):
    """The rows of ``adsb_residual`` (radars with matched plots)."""
    import pyarrow as pa
    keep = np.flatnonzero(res.n_plots > 0)
    cols = {"run_id": pa.array(np.full(len(keep), run_id, np.int32)),
            "radar_id": pa.array([res.radar_ids[r] for r in keep], pa.string()),
            "n_plots": pa.array(res.n_plots[keep].astype(np.int64)),
            "n_aircraft": pa.array(res.n_aircraft[keep].astype(np.int32)),
            "n_outliers": pa.array(res.n_outliers[keep].astype(np.int64))}
    for j, (name, unit) in enumerate((("range", "m"), ("azimuth", "deg"), ("along_track", "m"))):
        cols[f"{name}_rms_before_{unit}"] = pa.array(res.before[keep, j], pa.float64())
        cols[f"{name}_rms_after_{unit}"] = pa.array(res.after[keep, j], pa.float64())
    return pa.table(cols)
