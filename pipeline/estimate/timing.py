"""Clock offsets (method stage 4): pairwise along-track time differences, then per radar.

Entry point: :func:`clock_offsets`.  On corrected, straight fragments every
plot of radar a is matched in DuckDB (ASOF join on the along-track position)
to the segment of radar b's track it falls on; ``sql/estimate/timing/pair_fragments.sql``
returns per fragment and pair the sums of ``dt``.  The pair's offset is
pooled over fragments (outlying fragments, e.g. an unnoticed acceleration,
dropped by a median/MAD test), each weighted by its modelled variance (the
radars' along-track noise from the noise model over the ground speed), with a
standard error from that model scaled by the spread actually seen between
fragments, which are independent where single plots are not.  Per-radar
offsets follow by weighted least squares over all pairs with the contract's
gauge: estimable radars average zero, or a named reference radar is zero.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from pipeline.estimate import align as align_mod
from pipeline.estimate.reference import absolute_offsets
from pipeline.store import sqlfiles
from pipeline.errors import InputError

MIN_PAIR_FRAGMENTS = 3
MAD_CLIP = 5.0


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
    time_reference: str = "mean-zero"   # what offset_s is against: 'mean-zero', 'radar:ID' or 'adsb' (absolute)


def _fragment_estimates(rows, al, R):
    """Per (fragment, pair) row: offset of a relative to b, its modelled variance, plots."""
    fid = rows["fid"].astype(np.int64)
    a = rows["radar_a"].astype(np.int64)
    b = rows["radar_b"].astype(np.int64)
    n_ab = rows["n_ab"].astype(float)
    n_ba = rows["n_ba"].astype(float)
    n = n_ab + n_ba
    o = (rows["sum_ab"].astype(float) - rows["sum_ba"].astype(float)) / n
    # Each dt carries the probe plot's along-track noise; the straightened
    # track's line carries its radar's noise / sqrt(plots), common to the probes.
    key = al.g_fid.astype(np.int64) * R + al.g_radar
    order = np.argsort(key)
    ks = key[order]

    def var_of(radar):
        k = fid * R + radar
        pos = np.clip(np.searchsorted(ks, k), 0, len(ks) - 1)
        return np.where(ks[pos] == k, al.g_var_along[order[pos]], np.nan)
    var_a, var_b = var_of(a), var_of(b)
    v2 = np.maximum(rows["speed_mps"].astype(float), 1.0) ** 2
    n_a = rows["n_a"].astype(float)
    n_b = rows["n_b"].astype(float)
    var_o = ((n_ab * var_a + n_ba * var_b)
             + (n_ab ** 2 * var_b / n_b + n_ba ** 2 * var_a / n_a)) / (n * n * v2)
    return a, b, o, var_o, n


def _pool_pairs(rows, al, R, min_plots):
    """Weighted mean over fragments per radar pair, outlying fragments dropped."""
    if len(rows["fid"]) == 0:
        return []
    a, b, o, var_o, n = _fragment_estimates(rows, al, R)
    fid = rows["fid"].astype(np.int64)
    ok = np.isfinite(o) & np.isfinite(var_o) & (var_o > 0)
    a, b, o, var_o, n, fid = a[ok], b[ok], o[ok], var_o[ok], n[ok], fid[ok]
    out = []
    key = a * R + b
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for st, en in zip(starts, ends):       # one iteration per radar pair (tens), not per row
        idx = order[st:en]
        oi, vi, ni = o[idx], var_o[idx], n[idx]
        keep = np.ones(len(oi), dtype=bool)
        for _ in range(3):
            if keep.sum() < MIN_PAIR_FRAGMENTS:
                break
            w = 1.0 / vi[keep]
            mean = np.sum(w * oi[keep]) / w.sum()
            z = (oi - mean) / np.sqrt(vi)
            scale = 1.4826 * np.median(np.abs(z[keep]))
            new_keep = np.abs(z) <= MAD_CLIP * max(scale, 1e-6)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        oi, vi, ni, fi = oi[keep], vi[keep], ni[keep], fid[idx][keep]
        if len(oi) < MIN_PAIR_FRAGMENTS or ni.sum() < min_plots:
            continue
        w = 1.0 / vi
        mean = np.sum(w * oi) / w.sum()
        # The model's variance, scaled by the spread actually seen between fragments.
        chi2 = np.sum(w * (oi - mean) ** 2) / (len(oi) - 1)
        out.append((a[idx[0]], b[idx[0]], mean, np.sqrt(max(chi2, 1.0) / w.sum()), ni.sum(), len(oi),
                    (fi, oi, w)))
    return out


def _cluster_variance(pairs, sel, A, w, Ni, x):
    """Variance of the per-radar offsets with fragments as independent clusters.

    Pairs that share a fragment share its plots, so their estimates are
    correlated and weighted least squares over pairs alone would understate
    the error.  The offsets are linear in the per-fragment estimates o_f:
    ``x = G d``, ``d_p = sum_f w_f o_f / W_p``; summing each fragment's
    influence times its residual, then squaring per fragment, gives the
    cluster-robust (sandwich) variance.
    """
    G = Ni @ (A.T * w[None, :])                    # (members, pairs)
    fids, contrib = [], []
    for col, i in enumerate(sel):                  # per radar pair (tens)
        fi, oi, wi = pairs[i][6]
        e = oi - A[col] @ x
        contrib.append((wi * e / wi.sum())[:, None] * G[:, col][None, :])
        fids.append(fi)
    fids = np.concatenate(fids)
    contrib = np.concatenate(contrib)
    uniq, inv = np.unique(fids, return_inverse=True)
    S = np.zeros((len(uniq), G.shape[0]))
    np.add.at(S, inv, contrib)
    F = len(uniq)
    return np.einsum("fi,fi->i", S, S) * (F / max(F - 1, 1))


def _per_radar(pairs, R, candidates, reference):
    """WLS over pairs; returns offsets, sigmas, counts, estimable, reasons."""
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
        return offset, sigma, n_pairs, np.zeros(R, bool), reason, []
    pa_, pb_, d, s = (np.array([p[i] for p in pairs]) for i in range(4))
    for x in np.r_[pa_, pb_]:
        n_pairs[int(x)] += 1
    # Connected components of the pair graph: only the largest is tied together.
    parent = list(range(R))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x
    for x, y in zip(pa_, pb_):
        parent[find(int(x))] = find(int(y))
    comp = np.array([find(r) for r in range(R)])
    sizes = np.bincount(comp[n_pairs > 0], minlength=R) if (n_pairs > 0).any() else np.zeros(R, int)
    main = int(np.argmax(sizes))
    if reference is not None and n_pairs[reference] > 0:
        main = comp[reference]
    members = np.flatnonzero((comp == main) & (n_pairs > 0))
    for r in range(R):
        if r not in members and reason[r] is None:
            reason[r] = ("no radar pair with enough matched plots" if n_pairs[r] == 0
                         else "not connected to the other radars by pairs")
    notes = []
    if reference is not None and reference not in members:
        # A nightly job pinned to one radar keeps its clock offsets when that
        # radar has no matched pairs tonight: the mean-zero gauge, said aloud.
        why = ("its biases are not estimable in this run" if not candidates[reference]
               else "it has no clock-offset pairs linking it to the others")
        notes.append(f"{why}, so clock offsets are given with the mean-zero gauge (the estimable "
                     f"radars' offsets average zero) instead")
        reference = None
    pos = {int(r): i for i, r in enumerate(members)}
    sel = [i for i in range(len(pa_)) if int(pa_[i]) in pos and int(pb_[i]) in pos]
    A = np.zeros((len(sel), len(members)))
    for row, i in enumerate(sel):
        A[row, pos[int(pa_[i])]] = 1.0
        A[row, pos[int(pb_[i])]] = -1.0
    w = 1.0 / np.maximum(s[sel], 1e-4) ** 2
    N = A.T @ (A * w[:, None])
    rhs = A.T @ (w * d[sel])
    m = len(members)
    if reference is None:
        # Gauge: mean zero.  The minimum-norm solution of the singular system is it.
        Ni = np.linalg.pinv(N)
    else:
        keep = [i for i in range(m) if members[i] != reference]
        Ni = np.zeros((m, m))
        if keep:
            Ni[np.ix_(keep, keep)] = np.linalg.inv(N[np.ix_(keep, keep)])
    x = Ni @ rhs
    resid = d[sel] - A @ x
    dof = len(sel) - (m - 1)
    scale = max(float(np.sum(w * resid ** 2) / dof), 1.0) if dof > 0 else 1.0
    var_model = np.clip(np.diag(Ni), 0, None) * scale
    var_cluster = _cluster_variance(pairs, sel, A, w, Ni, x)
    offset[members] = x
    sigma[members] = np.sqrt(np.maximum(var_model, var_cluster))
    est = np.zeros(R, bool)
    est[members] = True
    return offset, sigma, n_pairs, est, reason, notes


def clock_offsets(con, network, biases, al, settings, bias_estimable, anchors=None) -> TimeResult:
    """Pairwise and per-radar clock offsets from the final alignment.

    With clock ``anchors`` (absolute offsets, e.g. from ADS-B) the gauge
    constant is fitted to them: the offsets become absolute
    (:func:`pipeline.estimate.reference.absolute_offsets`).
    """
    R = len(network)
    reference = None
    if settings.time_reference is not None:
        idx = network.index()
        if settings.time_reference not in idx:
            raise InputError(f"--time-reference {settings.time_reference!r} is not a radar of this run")
        reference = idx[settings.time_reference]
    masked = align_mod.Alignment(**{**al.__dict__, "g_used": al.g_used & bias_estimable[al.g_radar]})
    pts = align_mod.along_track_points(con, network, biases, masked, settings)
    con.register("track_points", pa.table(pts))
    try:
        rows = con.sql(sqlfiles.load("estimate/timing/pair_fragments")).fetchnumpy()
    finally:
        con.unregister("track_points")
    pairs = _pool_pairs(rows, al, R, settings.min_time_plots)
    offset, sigma, n_pairs, est, reason, notes = _per_radar(pairs, R, bias_estimable, reference)
    gauge = f"radar:{settings.time_reference}" if reference is not None and not notes else "mean-zero"
    offset, sigma, est, absolute = absolute_offsets(offset, sigma, est, anchors)
    if absolute:
        gauge = "adsb"
        reason = np.where(est, None, reason)
    arr = (lambda i, dt_: np.array([p[i] for p in pairs], dtype=dt_))
    return TimeResult(arr(0, np.int64), arr(1, np.int64), arr(2, float), arr(3, float), arr(4, np.int64),
                      arr(5, np.int64), offset, sigma, n_pairs, est, reason,
                      [f"--time-reference {settings.time_reference}: {n}" for n in notes], gauge)
