"""Clock offsets (method stage 4): pairwise along-track time differences, then per radar.

Entry point: :func:`clock_offsets`.  On corrected, straight fragments every
plot of radar a is matched in DuckDB (ASOF join on the along-track position)
to the segment of radar b's track it falls on; ``sql/timing/pair_fragments.sql``
returns per fragment and pair the sums of ``dt``.  The pair's offset is
pooled over fragments (outlying fragments, e.g. an unnoticed acceleration,
dropped by a median/MAD test) with a standard error from the spread between
fragments, which are independent where single plots are not.  Per-radar
offsets follow by weighted least squares over all pairs with the contract's
gauge: estimable radars average zero, or a named reference radar is zero.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from . import align as align_mod, sqlfiles
from .errors import InputError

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


def _pool_pairs(rows, min_plots):
    a = rows["radar_a"].astype(np.int64)
    b = rows["radar_b"].astype(np.int64)
    s_ab = np.nan_to_num(rows["sum_ab"].astype(float))
    s_ba = np.nan_to_num(rows["sum_ba"].astype(float))
    n = (np.nan_to_num(rows["n_ab"].astype(float)) + np.nan_to_num(rows["n_ba"].astype(float)))
    o = (s_ab - s_ba) / np.maximum(n, 1)
    out = []
    if len(a) == 0:
        return out
    key = a * 100000 + b
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for st, en in zip(starts, ends):       # one iteration per radar pair (tens), not per row
        idx = order[st:en]
        oi, ni = o[idx], n[idx]
        med = np.median(oi)
        mad = 1.4826 * np.median(np.abs(oi - med))
        keep = np.abs(oi - med) <= MAD_CLIP * max(mad, 1e-3)
        oi, ni = oi[keep], ni[keep]
        if len(oi) < MIN_PAIR_FRAGMENTS or ni.sum() < min_plots:
            continue
        mean = np.sum(ni * oi) / ni.sum()
        # Spread between fragments, weighted by plots: each fragment's variance ~ 1/n.
        var = np.sum(ni * (oi - mean) ** 2) / ((len(oi) - 1) * ni.sum())
        out.append((a[idx[0]], b[idx[0]], mean, np.sqrt(var), ni.sum(), len(oi)))
    return out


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
        return offset, sigma, n_pairs, np.zeros(R, bool), reason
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
    if reference is not None and reference not in members:
        raise InputError("time reference radar has no clock-offset pairs linking it to the others")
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
    offset[members] = x
    sigma[members] = np.sqrt(np.clip(np.diag(Ni), 0, None) * scale)
    est = np.zeros(R, bool)
    est[members] = True
    return offset, sigma, n_pairs, est, reason


def clock_offsets(con, network, biases, al, settings, bias_estimable) -> TimeResult:
    """Pairwise and per-radar clock offsets from the final alignment."""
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
        rows = con.sql(sqlfiles.load("timing/pair_fragments")).fetchnumpy()
    finally:
        con.unregister("track_points")
    pairs = _pool_pairs(rows, settings.min_time_plots)
    offset, sigma, n_pairs, est, reason = _per_radar(pairs, R, bias_estimable, reference)
    arr = (lambda i, dt_: np.array([p[i] for p in pairs], dtype=dt_))
    return TimeResult(arr(0, np.int64), arr(1, np.int64), arr(2, float), arr(3, float), arr(4, np.int64),
                      arr(5, np.int64), offset, sigma, n_pairs, est, reason)
