"""Alignment stage (method stages 1-2): fragments and their PCA alignment.

Entry point: :func:`align`.  Data flow:

1. ``sql/estimate/align/groups.sql`` cuts every aircraft's plots into fixed windows of
   ``fragment_s`` and keeps, per window, the radars with enough plots, when
   at least ``min_radars`` of them have (one aggregate pass, DuckDB).
2. ``sql/estimate/align/plots.sql`` streams those plots as Arrow batches
   (:mod:`pipeline.estimate.align_plots`, which keeps them in memory for the
   next iterations when they fit); each block is corrected by the current
   biases, placed in ECEF on WGS84, and reduced with ``np.bincount`` into
   per-(fragment, radar) sums.  No per-row or per-fragment Python loop.
3. From the sums, :mod:`pipeline.estimate.lines` forms each fragment's frame,
   each radar's own line and the fragment's mean line (the PCA of method
   stage 2) and every radar's cross-track coordinate ``y``, so that
   ``D_ij = y_i - y_j``; :func:`_judge` decides which radars and fragments
   are used (straightness gate, estimable radars, ``min_radars``) and why
   the others are not.

The stage runs on plots corrected by any set of biases without rewriting the
stored plots, and on any time slice.
"""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Callable

import duckdb
import numpy as np

from pipeline import geodesy
from pipeline.estimate import align_plots, lines, noise
from pipeline.store import sqlfiles
from pipeline.estimate.model import Biases, Network, corrected_ecef
from pipeline.settings import RunSettings

FAR_PAST = dt.datetime(1, 1, 1)
FAR_FUTURE = dt.datetime(9999, 12, 31)


# Reasons by code (0: used); kept as small integers in the hot path.
# A group (one radar's plots in one fragment) is judged in this order:
GROUP_REASONS = (None, "not straight", "too few plots after correction", "fragment not used",
                 "radar not estimable")
G_USED, G_NOT_STRAIGHT, G_TOO_FEW_PLOTS, G_FRAGMENT_NOT_USED, G_RADAR_NOT_ESTIMABLE = range(5)
# A fragment is not used when fewer than min_radars of its groups are usable;
# its reason is what cost it the others: the first of these causes that any of
# its groups has.  A bend comes first: a radar that sees one sees the aircraft
# turn.  The last reason is left for groups formed with a smaller min_radars
# than the alignment's.
FRAGMENT_REASONS = (None, "not straight (turn or manoeuvre)", "radar not estimable",
                    "too few plots after correction", "too few radars")
F_USED, F_NOT_STRAIGHT, F_RADAR_NOT_ESTIMABLE, F_TOO_FEW_PLOTS, F_TOO_FEW_RADARS = range(5)
_FRAGMENT_CAUSES = ((G_NOT_STRAIGHT, F_NOT_STRAIGHT), (G_RADAR_NOT_ESTIMABLE, F_RADAR_NOT_ESTIMABLE),
                    (G_TOO_FEW_PLOTS, F_TOO_FEW_PLOTS))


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


def window_params(settings: RunSettings) -> dict:
    """The plot queries' bound parameters: the fragment length (us) and the run's window."""
    return {"fragment_us": int(round(settings.fragment_s * 1e6)), **window(settings)}


def form_groups(con: duckdb.DuckDBPyConnection, settings: RunSettings) -> None:
    """Create the temp table frag_groups for the settings' slice (with its groups' pressure figures)."""
    params = window_params(settings)
    # An archive of geometric heights without special targets (most) skips
    # their per-plot work in the pass (a third of it); the check is cheap.
    pressure, special = con.execute(sqlfiles.load("estimate/align/slice_kinds"), window(settings)).fetchall()[0]
    params.update(min_plots=settings.min_plots_per_radar, min_radars=settings.min_radars,
                  pressure=bool(pressure), special=bool(special))
    con.execute(sqlfiles.load("estimate/align/groups"), params)
    align_plots.forget(con)


def group_table(con, network: Network):
    """Numeric per-group columns of frag_groups (gid order) and the radar index of each."""
    cols = con.execute(sqlfiles.load("estimate/align/group_table"), {"radars": network.radar_ids}).fetchnumpy()
    return cols, cols["radar_idx"].astype(np.int32)


def fragment_table(con):
    """Per-fragment aircraft_id, first and last plot time (fid order)."""
    return con.sql(sqlfiles.load("estimate/align/fragment_table")).fetchnumpy()


@dataclass
class _Verdict:
    """Which groups and fragments are used, and the reason codes of the others."""

    g_usable: np.ndarray       # enough plots, straight, radar estimable (used if its fragment is)
    g_used: np.ndarray
    g_reason_code: np.ndarray
    f_n_usable: np.ndarray
    f_used: np.ndarray
    f_reason_code: np.ndarray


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
    # frag_groups' tables are the same on every pass until it is formed again.
    cols, g_radar = align_plots.memo(con, ("groups", tuple(network.radar_ids)), lambda: group_table(con, network))
    frags = align_plots.memo(con, "fragments", lambda: fragment_table(con))
    sums = align_plots.group_sums(con, window_params(settings), settings, network, biases, g_radar,
                                  int(cols["n_plots"].sum()), progress)
    return assemble(network, settings, cols["fid"].astype(np.int64), g_radar, sums, frags,
                    noise_model, excluded_radars)


def assemble(network: Network, settings: RunSettings, g_fid: np.ndarray, g_radar: np.ndarray,
             sums: np.ndarray, frags: dict, noise_model: noise.NoiseModel | None = None,
             excluded_radars: np.ndarray | None = None) -> Alignment:
    """The alignment from the groups' plot sums (:func:`align` once it has read the plots).

    ``g_fid``, ``g_radar`` (G,): fragment and radar index of each group (gid
    order); ``sums``: :func:`pipeline.estimate.align_plots.group_sums`;
    ``frags``: aircraft_id, t_min, t_max per fragment (fid order).  A pooled
    run assembles its days' sums here, on the client.
    """
    n_frag = int(g_fid.max()) + 1 if len(g_radar) else 0
    g_n, g_ecef, g_cov_ecef, site_rel = lines.group_moments(network, g_radar, sums, site_relative=True,
                                                              deferred=True)
    frames = lines.fragment_frames(g_fid, g_n, g_ecef, n_frag)
    groups = lines.group_geometry(network, g_fid, g_radar, g_n, g_ecef, g_cov_ecef, frames, site_rel)
    slant, height = groups.polar[:, 0], groups.polar[:, 2]
    if noise_model is None:
        noise_model, projected = _fit_noise(groups, network, settings)
    else:
        projected = noise_model.projection_of(groups.radar, slant, height)
    # The noise's ground projection and scales at each centroid, once for all the directions below.
    scales = noise_model.ground_scales(groups.radar, projected)
    expected_own_var = noise_model.variance_along(groups.radar, groups.own_normal, groups.radial,
                                                  slant, height, projected, scales)
    verdict = _judge(groups, expected_own_var, n_frag, settings, excluded_radars)
    # Over the usable groups: the same as the used ones in a used fragment, and a
    # fragment left with one usable radar still gets that radar's line (stored).
    mean = lines.mean_lines(groups, verdict.g_usable, n_frag)
    g_y, g_sigma_y, var_along = lines.cross_track(groups, mean, noise_model, projected, scales)
    return Alignment(
        g_fid=g_fid, g_radar=g_radar, g_n=groups.n, g_ecef=groups.ecef, g_en=groups.en,
        g_cov=groups.cov, g_own_var=groups.own_var, g_expected_var=expected_own_var,
        g_used=verdict.g_used, g_reason_code=verdict.g_reason_code,
        g_y=g_y, g_sigma_y=g_sigma_y, g_var_along=var_along, g_polar=groups.polar,
        f_aircraft=np.asarray(frags["aircraft_id"], dtype=object),
        f_t_min=np.asarray(frags["t_min"]).astype("datetime64[us]"),
        f_t_max=np.asarray(frags["t_max"]).astype("datetime64[us]"),
        f_centre=frames.lla, f_basis=frames.basis,
        f_heading_deg=np.degrees(mean.heading), f_normal_en=mean.normal_en,
        f_cross_rms=np.sqrt(np.maximum(mean.var_cross, 0.0)),
        f_length=np.sqrt(12.0 * np.maximum(mean.var_along, 0.0)),
        f_n_radars=np.bincount(g_fid, minlength=n_frag), f_n_used=verdict.f_n_usable,
        f_n_plots=frames.n_plots.astype(np.int64),
        f_used=verdict.f_used, f_reason_code=verdict.f_reason_code, noise_model=noise_model,
        n_plots=int(groups.n.sum()),
    )


def _fit_noise(groups: lines.Groups, network: Network, settings: RunSettings):
    """Each radar's noise from the scatter about its own line, over the groups with enough plots.

    Returns the model and its ground projection (:meth:`noise.NoiseModel.projection_of`) at every group.
    """
    f = groups.n >= settings.min_plots_per_radar
    site_h_m = np.array([s.height_m for s in network.sites], dtype=float)
    projected = noise.projection(groups.polar[:, 0], site_h_m[groups.radar], groups.polar[:, 2])
    model = noise.fit(groups.radar, groups.scatter_var, groups.own_normal, groups.radial, groups.polar[:, 0],
                      len(network), settings, groups.dof, height_m=groups.polar[:, 2], site_h_m=site_h_m,
                      projected=projected, select=f)
    return model, projected


def _judge(groups: lines.Groups, expected_own_var, n_frag: int, settings: RunSettings,
           excluded_radars) -> _Verdict:
    """Which groups count in their fragment's line, which fragments are used, and why not.

    A group is usable with enough plots left after correction, passing the
    straightness gate (chi-square test of its scatter about its own line
    against the noise model) and of a radar whose biases are estimable; a
    fragment is used with at least ``min_radars`` usable groups.
    """
    dof = groups.dof
    enough_plots = groups.n >= settings.min_plots_per_radar
    critical = noise.chi2_ratio(settings.straightness_p, dof)
    straight = (groups.scatter_var <= critical * expected_own_var) & enough_plots
    excluded = (excluded_radars[groups.radar] if excluded_radars is not None
                else np.zeros(len(groups.radar), dtype=bool))
    usable = straight & ~excluded
    f_n_usable = np.bincount(groups.fid, weights=usable, minlength=n_frag).astype(np.int64)
    f_used = f_n_usable >= settings.min_radars
    g_used = usable & f_used[groups.fid]
    g_reason_code = np.select([~enough_plots, ~straight, excluded, ~g_used],
                              [G_TOO_FEW_PLOTS, G_NOT_STRAIGHT, G_RADAR_NOT_ESTIMABLE, G_FRAGMENT_NOT_USED],
                              G_USED).astype(np.int8)
    f_reason_code = _fragment_reasons(groups.fid, g_reason_code, f_used)
    return _Verdict(g_usable=usable, g_used=g_used, g_reason_code=g_reason_code, f_n_usable=f_n_usable,
                    f_used=f_used, f_reason_code=f_reason_code)


def _fragment_reasons(g_fid, g_reason_code, f_used) -> np.ndarray:
    """(F,) int8 code into FRAGMENT_REASONS: the first cause in _FRAGMENT_CAUSES among its groups."""
    n_frag = len(f_used)

    def has(code):
        return np.bincount(g_fid, weights=g_reason_code == code, minlength=n_frag) > 0
    return np.select([f_used] + [has(g) for g, _ in _FRAGMENT_CAUSES],
                     [F_USED] + [f for _, f in _FRAGMENT_CAUSES], F_TOO_FEW_RADARS).astype(np.int8)


def pairs(al: Alignment):
    """All radar pairs (i < j in radar order) of the used groups of every used fragment.

    Returns (fid, group_a, group_b) index arrays; ``D = y_a - y_b``.
    """
    used = np.flatnonzero(al.g_used)
    if used.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    f_used, r_used = al.g_fid[used], al.g_radar[used]
    # form_groups makes the groups in (fragment, radar) order: the sort (a third of the
    # result tables' pair work on 24 h) only when they are not; strictly ordered, no ties to keep.
    ordered = bool(np.all((f_used[1:] > f_used[:-1]) | ((f_used[1:] == f_used[:-1]) & (r_used[1:] > r_used[:-1]))))
    order = used if ordered else used[np.lexsort((r_used, f_used))]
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

    def along_block(gid, radar, rng, az, alt, t_s):
        keep = al.g_used[gid]
        gid, t_s, rng, az, alt = gid[keep], t_s[keep], rng[keep], az[keep], alt[keep]
        idx = radar if np.ndim(radar) == 0 else radar[keep]
        fid = al.g_fid[gid]
        x, y, z = corrected_ecef(network, biases, idx, rng, az, alt)
        c = centre_ecef[fid]
        dv = d_ecef[fid]
        along = (x - c[:, 0]) * dv[:, 0] + (y - c[:, 1]) * dv[:, 1] + (z - c[:, 2]) * dv[:, 2]
        return fid.astype(np.int32), np.broadcast_to(np.int16(idx), fid.shape), t_s - t_start[fid], along

    blocks = align_plots.plot_blocks(con, window_params(settings), settings, al.g_radar, int(al.g_n.sum()))
    parts = list(zip(*align_plots.map_blocks(along_block, blocks)))
    return {k: (np.concatenate(parts[i]) if parts else np.zeros(0))
            for i, k in enumerate(("fid", "radar", "time_s", "along_m"))}
