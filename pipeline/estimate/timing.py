"""Clock offsets (method stage 4): per-fragment along-track fits, then per radar.

Entry point: :func:`clock_offsets`.  On corrected, straight fragments each
radar's plots are summed (:mod:`pipeline.estimate.timing_sums`) and
:mod:`pipeline.estimate.timing_fit` fits one along-track motion per fragment,
a polynomial in true time shared by its radars (exact under constant
acceleration), shifted by each radar's clock offset; groups whose
scatter about it fails a chi-square test are dropped.  A pair's offset is
pooled over fragments (outlying fragments dropped by a median/MAD test),
each weighted by its modelled variance, with a standard error from that
model scaled by the spread actually seen between fragments.  Per-radar
offsets follow by weighted least squares over all pairs, with standard
errors clustered by aircraft (the fragments of one aircraft share its
manoeuvres and its transponder), and either the contract's gauge
(estimable radars average zero, or a named reference radar is zero) or, with
clock anchors (:class:`pipeline.estimate.anchors.ClockAnchor`), none: the
offsets are then absolute, radar time stamp minus GNSS time.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from pipeline import geodesy
from pipeline.estimate import noise, timing_fit
from pipeline.estimate.timing_sums import track_moments
from pipeline.errors import InputError

MIN_PAIR_FRAGMENTS = 3
MAD_CLIP = 5.0
GAUGE_MEAN_ZERO = "relative: the estimable radars' offsets average zero"


@dataclass
class TimeResult:
    pair_a: np.ndarray            # radar indices
    pair_b: np.ndarray
    pair_offset_s: np.ndarray     # offset of a relative to b
    pair_sigma_s: np.ndarray
    pair_n_plots: np.ndarray
    pair_n_fragments: np.ndarray
    offset_s: np.ndarray          # (R,) per radar, NaN where not estimable
    sigma_s: np.ndarray
    n_pairs: np.ndarray
    estimable: np.ndarray
    reason: np.ndarray
    warnings: list[str] = field(default_factory=list)   # a gauge that fell back, said in words
    time_reference: str = "mean-zero"   # what offset_s is against: 'mean-zero', 'radar:ID' or the anchors' source
    absolute: bool = False        # True: offsets are radar time stamp minus GNSS time (clock anchors)
    gauge: str = GAUGE_MEAN_ZERO  # what the offsets are relative to, in words
    n_groups_gated: int = 0       # (fragment, radar) groups dropped by the along-track chi-square test


def _group_lookup(al, fid, radar, R):
    """Index into the alignment's groups of each (fid, radar), -1 where absent."""
    key = al.g_fid.astype(np.int64) * R + al.g_radar
    # The alignment numbers its groups in (fid, radar) order: then they need no sort.
    order = None if np.all(key[1:] > key[:-1]) else np.argsort(key)
    ks = key if order is None else key[order]
    k = fid.astype(np.int64) * R + radar
    pos = np.clip(np.searchsorted(ks, k), 0, max(len(ks) - 1, 0))
    if not len(ks):
        return np.full(len(k), -1)
    return np.where(ks[pos] == k, pos if order is None else order[pos], -1)


def _alignment_terms(network, al, bias_estimable, need_geometry):
    """What the stage needs of the alignment alone: each fragment's aircraft cluster (F,), the
    groups the moments can hold (used, of estimable radars; sorted) and their :func:`_group_geometry`
    (None unless ``need_geometry``)."""
    # Fragments of one aircraft are one cluster of the standard errors.
    _, cluster = np.unique(np.asarray(al.f_aircraft, dtype=str), return_inverse=True)
    candidates = np.flatnonzero(al.g_used & bias_estimable[al.g_radar])
    geometry = _group_geometry(network, al, candidates) if need_geometry and len(candidates) else None
    return cluster, candidates, geometry


def _group_geometry(network, al, g):
    """Per group ``g``: radial and track unit vectors (east, north), ground range m, dg/dr, slant m."""
    # Rows gathered by np.take: numpy's fancy index of rows of 2-D and 3-D arrays costs 5-10x.
    fid, radar = al.g_fid[g], al.g_radar[g]
    basis = np.take(al.f_basis[:, :2, :], fid, axis=0)
    centre = np.take(np.stack(geodesy.geodetic_to_ecef(al.f_centre[:, 0], al.f_centre[:, 1], al.f_centre[:, 2]), -1),
                     fid, axis=0)
    site_en = np.einsum("gij,gj->gi", basis, np.take(network.frames.ecef, radar, axis=0) - centre)
    radial = np.take(al.g_en, g, axis=0) - site_en
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1), 1.0)[:, None]
    site_h = np.array([s.height_m for s in network.sites])[radar]
    polar = np.take(al.g_polar, g, axis=0)
    ground, dg_dr = noise.ground_range_m(polar[:, 0], site_h, polar[:, 2])
    return radial, np.take(al.direction_en(), fid, axis=0), ground, dg_dr, polar[:, 0]


def transponder_along_shift_m(network, al, g, fragment_range_offset_m, geometry=None):
    """Along-track displacement (m) of group ``g``'s plots by its aircraft's range offset.

    A transponder offset rho lengthens every radar's slant range alike; on
    the ground the plot moves outward by rho * d(ground)/d(slant) along the
    radial direction, which projected on the track direction differs from
    radar to radar and would otherwise read as a clock offset of rho * cos / v.
    ``geometry``: :func:`_group_geometry` of ``g``, when the caller has it.
    """
    radial, direction, _, dg_dr, _ = geometry or _group_geometry(network, al, g)
    rho = np.asarray(fragment_range_offset_m, dtype=float)[al.g_fid[g]]
    return rho * dg_dr * np.einsum("gi,gi->g", radial, direction)


def bias_sensitivity_m(network, al, g, k, geometry=None):
    """(G, k) along-track displacement (m) of group ``g``'s plots per unit error of its radar's biases.

    Columns: azimuth (per deg: g * pi/180 across the radial, projected on the
    track), range (per m: dg/dr along the radial, projected) and, with k = 3,
    range gain (per unit: slant range times that).  A radar's bias error is
    common to all its fragments, so its effect on the clocks is not in their
    scatter: it is propagated from the solve's covariance.
    """
    radial, direction, ground, dg_dr, slant = geometry or _group_geometry(network, al, g)
    along_radial = np.einsum("gi,gi->g", radial, direction)
    across = radial[:, 1] * direction[:, 0] - radial[:, 0] * direction[:, 1]   # clockwise tangent . track
    cols = [ground * np.radians(1.0) * across, dg_dr * along_radial, slant * dg_dr * along_radial]
    return np.stack(cols[:k], -1)


def _pair_jacobians(pairs, fo, sens, R, k):
    """(P, R*k): each pooled pair offset's derivative (s) by every radar's bias parameters.

    One weighted bincount per parameter over all pairs' fragments (a loop
    over pairs made a small product per pair: 0.35 s at 24 h against 0.05).
    """
    P = len(pairs)
    rows = np.concatenate([p[7] for p in pairs])
    w = np.concatenate([p[6][2] for p in pairs])
    pair = np.repeat(np.arange(P), [len(p[7]) for p in pairs])
    # A group displaced forward by ds looks early by ds / v: its radar's offset drops.
    c = w / np.maximum(fo.speed_mps[rows], timing_fit.MIN_SPEED_MPS)
    c /= np.array([p[6][2].sum() for p in pairs])[pair]
    ga, gb = fo.group_a[rows], fo.group_b[rows]
    # Gathers of one column at a time: numpy's row gather of an (n, 3) array costs 4x.
    sens_t = np.ascontiguousarray(np.asarray(sens).T)
    width = R * k
    # Each row's first column of its pair's a and b blocks (a != b: they never coincide).
    at_a = (np.arange(P) * width + np.array([p[0] for p in pairs], dtype=np.int64) * k)[pair]
    at_b = (np.arange(P) * width + np.array([p[1] for p in pairs], dtype=np.int64) * k)[pair]
    out = np.zeros(P * width)
    for j in range(k):
        out += np.bincount(at_a + j, weights=-c * sens_t[j][ga], minlength=P * width)
        out += np.bincount(at_b + j, weights=c * sens_t[j][gb], minlength=P * width)
    return out.reshape(P, width)


def mad_kept(offset_s: np.ndarray, var_s2: np.ndarray) -> np.ndarray:
    """Which of one radar pair's fragment offsets (s, variances s^2) are kept: up to three rounds
    of dropping those beyond MAD_CLIP robust sigmas (the normalised MAD of their z-scores) of the
    kept ones' weighted mean, stopping when fewer than MIN_PAIR_FRAGMENTS remain or nothing moves."""
    keep = np.ones(len(offset_s), dtype=bool)
    for _ in range(3):
        if keep.sum() < MIN_PAIR_FRAGMENTS:
            break
        w = 1.0 / var_s2[keep]
        mean = np.sum(w * offset_s[keep]) / w.sum()
        z = (offset_s - mean) / np.sqrt(var_s2)
        scale = 1.4826 * np.median(np.abs(z[keep]))
        new_keep = np.abs(z) <= MAD_CLIP * max(scale, 1e-6)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return keep


def _pool_pairs(fo, cluster_of_fid, min_plots):
    """Weighted mean over fragments per radar pair, outlying fragments dropped.

    Returns per pooled pair (a, b, offset s, sigma s, plots, fragments,
    (aircraft cluster, offset s, weight 1/s^2) of its kept fragments, their
    rows of ``fo``).  The rows are sorted once by pair (a radix sort of the
    small pair keys), so each pair's fragments are a slice, in ``fo``'s order.
    """
    ok = np.isfinite(fo.offset_s) & np.isfinite(fo.var_s2) & (fo.var_s2 > 0)
    row = np.flatnonzero(ok)
    if len(row) == 0:
        return []
    a, b = fo.radar_a[row], fo.radar_b[row]
    R = int(max(a.max(), b.max())) + 1
    key = a * R + b
    # numpy's stable sort of 16-bit integers is a radix sort (a tenth of int64's merge sort here).
    order = np.argsort(key.astype(np.uint16) if R * R < 2 ** 16 else key, kind="stable")
    row, key_s = row[order], key[order]
    o, var_o, n, fid = fo.offset_s[row], fo.var_s2[row], fo.n_plots[row], fo.fid[row]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    ends = np.r_[starts[1:], len(row)]
    out = []
    for st, en in zip(starts, ends):       # one iteration per radar pair (tens), not per row
        oi, vi, ni = o[st:en], var_o[st:en], n[st:en]
        keep = mad_kept(oi, vi)
        if keep.all():
            fi, ri = fid[st:en], row[st:en]
        else:
            oi, vi, ni, fi, ri = oi[keep], vi[keep], ni[keep], fid[st:en][keep], row[st:en][keep]
        if len(oi) < MIN_PAIR_FRAGMENTS or ni.sum() < min_plots:
            continue
        w = 1.0 / vi
        mean = np.sum(w * oi) / w.sum()
        # The model's variance, scaled by the spread actually seen between fragments.
        chi2 = np.sum(w * (oi - mean) ** 2) / (len(oi) - 1)
        out.append((int(key_s[st] // R), int(key_s[st] % R), mean, np.sqrt(max(chi2, 1.0) / w.sum()), ni.sum(),
                    len(oi), (cluster_of_fid[fi], oi, w), ri))
    return out


def _cluster_variance(pairs, sel, A, w, Ni, x):
    """Variance of the per-radar offsets with aircraft as independent clusters.

    Pairs that share a fragment share its plots, and the fragments of one
    aircraft share its manoeuvres and transponder, so their estimates are
    correlated and weighted least squares over pairs alone would understate
    the error.  The offsets are linear in the per-fragment estimates o_f:
    ``x = G d``, ``d_p = sum_f w_f o_f / W_p``; summing each fragment's
    influence times its residual per aircraft, then squaring per aircraft,
    gives the cluster-robust (sandwich) variance.
    """
    G = Ni @ (A.T * w[None, :])                    # (members, pairs)
    fids, coef = [], []
    for col, i in enumerate(sel):                  # per radar pair (tens)
        fi, oi, wi = pairs[i][6]
        e = oi - A[col] @ x
        coef.append(wi * e / wi.sum())
        fids.append(fi)
    col_of = np.repeat(np.arange(len(sel)), [len(f) for f in fids])
    # The clusters are small integers (aircraft numbers): numbered by a table, not a sort.
    cl = np.concatenate(fids)
    present = np.bincount(cl) > 0
    inv = (np.cumsum(present) - 1)[cl]
    F = int(present.sum())
    # A fragment's influence on the members is its coefficient times its pair's
    # column of G: summed per (aircraft, pair) first, one bincount, then per
    # aircraft through G (a bincount per member over every fragment: 3x the CPU).
    per_pair = np.bincount(inv * len(sel) + col_of, weights=np.concatenate(coef),
                           minlength=F * len(sel)).reshape(F, len(sel))
    S = per_pair @ G.T
    return np.einsum("fi,fi->i", S, S) * (F / max(F - 1, 1))


def _components(pa_, pb_, R):
    """Connected component label of every radar in the pair graph."""
    parent = list(range(R))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x
    for x, y in zip(pa_, pb_):
        parent[find(int(x))] = find(int(y))
    return np.array([find(r) for r in range(R)])


def _per_radar(pairs, R, candidates, reference, clock_anchors=(), pair_jac=None, bias_cov=None):
    """WLS over pairs (and clock anchors); offsets, sigmas, counts, estimable, reasons, notes, absolute.

    With clock anchors of radars in the solved component there is no gauge:
    each anchor is an observation ``offset_s +- sigma_s`` of its radar's
    offset, and the others follow through the pairs.  ``pair_jac`` (P, n)
    and ``bias_cov`` (n, n): the pairs' derivatives by the bias parameters
    and those parameters' covariance, whose effect is added to the variance.
    """
    offset = np.full(R, np.nan)
    sigma = np.full(R, np.nan)
    n_pairs = np.zeros(R, dtype=np.int64)
    reason = np.full(R, None, dtype=object)
    for r in range(R):
        if not candidates[r]:
            reason[r] = "biases not estimable"
    if not pairs:
        for r in range(R):
            reason[r] = reason[r] or "no radar pair with enough matched plots"
        return offset, sigma, n_pairs, np.zeros(R, bool), reason, [], False
    pa_, pb_, d, s = (np.array([p[i] for p in pairs]) for i in range(4))
    for x in np.r_[pa_, pb_]:
        n_pairs[int(x)] += 1
    # Connected components of the pair graph: only the largest is tied together.
    comp = _components(pa_, pb_, R)
    sizes = np.bincount(comp[n_pairs > 0], minlength=R) if (n_pairs > 0).any() else np.zeros(R, int)
    anchors = [c for c in clock_anchors if 0 <= c.radar < R and n_pairs[c.radar] > 0
               and np.isfinite(c.offset_s) and c.sigma_s > 0]
    main = int(np.argmax(sizes))
    if anchors:
        # The largest component holding an anchor: its offsets become absolute.
        main = max({int(comp[c.radar]) for c in anchors}, key=lambda k: sizes[k])
    elif reference is not None and n_pairs[reference] > 0:
        main = comp[reference]
    members = np.flatnonzero((comp == main) & (n_pairs > 0))
    for r in range(R):
        if r not in members and reason[r] is None:
            reason[r] = ("no radar pair with enough matched plots" if n_pairs[r] == 0
                         else "not connected to the other radars by pairs")
    notes = []
    pos = {int(r): i for i, r in enumerate(members)}
    anchors = [c for c in anchors if c.radar in pos]
    if anchors and reference is not None:
        notes.append("clock anchors make the offsets absolute (radar time stamp minus GNSS time), "
                     "so the time reference is not used")
        reference = None
    if reference is not None and reference not in members:
        # A nightly job pinned to one radar keeps its clock offsets when that
        # radar has no matched pairs tonight: the mean-zero gauge, said aloud.
        why = ("its biases are not estimable in this run" if not candidates[reference]
               else "it has no clock-offset pairs linking it to the others")
        notes.append(f"{why}, so clock offsets are given with the mean-zero gauge (the estimable "
                     f"radars' offsets average zero) instead")
        reference = None
    sel = [i for i in range(len(pa_)) if int(pa_[i]) in pos and int(pb_[i]) in pos]
    A = np.zeros((len(sel), len(members)))
    for row, i in enumerate(sel):
        A[row, pos[int(pa_[i])]] = 1.0
        A[row, pos[int(pb_[i])]] = -1.0
    w = 1.0 / np.maximum(s[sel], 1e-4) ** 2
    N = A.T @ (A * w[:, None])
    rhs = A.T @ (w * d[sel])
    m = len(members)
    a_col = np.array([pos[c.radar] for c in anchors], dtype=np.int64)
    a_val = np.array([c.offset_s for c in anchors], dtype=float)
    a_w = np.array([1.0 / c.sigma_s ** 2 for c in anchors], dtype=float)
    if anchors:
        np.add.at(N, (a_col, a_col), a_w)
        np.add.at(rhs, a_col, a_w * a_val)
        Ni = np.linalg.inv(N)
    elif reference is None:
        # Gauge: mean zero.  The minimum-norm solution of the singular system is it.
        Ni = np.linalg.pinv(N)
    else:
        keep = [i for i in range(m) if members[i] != reference]
        Ni = np.zeros((m, m))
        if keep:
            Ni[np.ix_(keep, keep)] = np.linalg.inv(N[np.ix_(keep, keep)])
    x = Ni @ rhs
    resid = d[sel] - A @ x
    a_resid = a_val - x[a_col]
    dof = len(sel) + len(anchors) - (m - (0 if anchors else 1))
    chi2 = float(np.sum(w * resid ** 2) + np.sum(a_w * a_resid ** 2))
    scale = max(chi2 / dof, 1.0) if dof > 0 else 1.0
    var_model = np.clip(np.diag(Ni), 0, None) * scale
    # Anchors are independent of the network's fragments: their own clusters.
    var_cluster = _cluster_variance(pairs, sel, A, w, Ni, x) + (Ni[:, a_col] ** 2 @ a_w)
    var_bias = 0.0
    if pair_jac is not None and bias_cov is not None:
        jx = Ni @ (A.T * w[None, :]) @ pair_jac[sel]
        var_bias = np.einsum("ij,jk,ik->i", jx, np.nan_to_num(bias_cov), jx)
    offset[members] = x
    sigma[members] = np.sqrt(np.maximum(var_model, var_cluster) + var_bias)
    est = np.zeros(R, bool)
    est[members] = True
    return offset, sigma, n_pairs, est, reason, notes, bool(anchors)


def clock_offsets(con, network, biases, al, settings, bias_estimable,
                  fragment_range_offset_m=None, anchors=None, bias_cov=None, moments=None) -> TimeResult:
    """Pairwise and per-radar clock offsets (s) from the final alignment.

    ``fragment_range_offset_m`` (F,), optional: each fragment's estimated
    per-aircraft range offset (m, added by the transponder to every radar's
    slant range); its along-track effect on each radar's plots is removed
    before the fit.  ``anchors`` (:class:`pipeline.estimate.anchors.Anchors`),
    optional: its ``clock`` entries make the offsets absolute.  ``bias_cov``
    (R*k, R*k), optional: the biases' covariance (``Increment.cov``; per radar
    azimuth deg, range m[, gain]), propagated into the offsets' sigmas.
    ``moments``: :func:`track_moments` made elsewhere (a pooled run's days);
    ``con`` is then not read.
    """
    R = len(network)
    reference = None
    if settings.time_reference is not None:
        idx = network.index()
        if settings.time_reference not in idx:
            raise InputError(f"--time-reference {settings.time_reference!r} is not a radar of this run")
        reference = idx[settings.time_reference]
    # Both corrections below need the same per-group geometry: made once.
    need_geometry = fragment_range_offset_m is not None or bias_cov is not None
    if moments is None:
        # The pass over the plots runs on the compute threads; this thread
        # meanwhile makes what needs only the alignment (it would wait idle).
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="radalign-clock") as pool:
            pending = pool.submit(track_moments, con, network, biases, al, settings, bias_estimable)
            cluster, candidates, candidate_geometry = _alignment_terms(network, al, bias_estimable, need_geometry)
            mom = pending.result()
    else:
        mom = moments
        cluster, candidates, candidate_geometry = _alignment_terms(network, al, bias_estimable, False)
    g = _group_lookup(al, mom["fid"], mom["radar"], R)
    var_along = np.where(g >= 0, al.g_var_along[np.maximum(g, 0)], np.nan)
    shift = None
    geometry = None
    if len(g) and need_geometry:
        # track_moments' groups are candidates: their rows of the geometry made meanwhile.
        if candidate_geometry is not None:
            # One search for all five arrays, their rows gathered by np.take (as in _group_geometry).
            at = np.searchsorted(candidates, g)
            geometry = tuple(np.take(x, at, axis=0) for x in candidate_geometry)
        else:
            geometry = _group_geometry(network, al, np.maximum(g, 0))
    if fragment_range_offset_m is not None and len(g):
        shift = np.where(g >= 0, transponder_along_shift_m(network, al, np.maximum(g, 0),
                                                           fragment_range_offset_m, geometry), 0.0)
    fo = timing_fit.fit(mom, var_along, shift)
    pairs = _pool_pairs(fo, cluster, settings.min_time_plots)
    clock = list(anchors.clock) if anchors is not None else []
    pair_jac = None
    if bias_cov is not None and pairs:
        k = int(np.shape(bias_cov)[0]) // R
        sens = bias_sensitivity_m(network, al, np.maximum(g, 0), k, geometry)
        pair_jac = _pair_jacobians(pairs, fo, sens, R, k)
    offset, sigma, n_pairs, est, reason, notes, absolute = _per_radar(pairs, R, bias_estimable, reference, clock,
                                                                      pair_jac, bias_cov)
    if absolute:
        gauge = (f"absolute: radar time stamp minus GNSS time, from "
                 f"{sum(1 for c in clock if est[c.radar])} clock anchor(s)")
        time_reference = anchors.source if anchors.source != "network" else "anchors"
    elif reference is not None and est[reference] and not notes:
        gauge = f"relative: radar {settings.time_reference}'s offset is zero"
        time_reference = f"radar:{settings.time_reference}"
    else:
        gauge, time_reference = GAUGE_MEAN_ZERO, "mean-zero"
    arr = (lambda i, dt_: np.array([p[i] for p in pairs], dtype=dt_))
    return TimeResult(arr(0, np.int64), arr(1, np.int64), arr(2, float), arr(3, float), arr(4, np.int64),
                      arr(5, np.int64), offset, sigma, n_pairs, est, reason,
                      [f"--time-reference {settings.time_reference}: {n}" for n in notes],
                      time_reference, absolute, gauge, fo.n_groups_gated)
