"""The previous pooling of fragment offsets per radar pair and its Jacobians (a loop over pairs), kept for
tests/estimate/test_clock_fast.py to pin the array versions in pipeline.estimate.timing against (the
per-pair outlier clip, timing.mad_kept, is the same function in both)."""
from __future__ import annotations

import numpy as np

from pipeline.estimate import timing_fit
from pipeline.estimate.timing import MIN_PAIR_FRAGMENTS, mad_kept


def pair_jacobians(pairs, fo, sens, R, k):
    out = np.zeros((len(pairs), R * k))
    for i, p in enumerate(pairs):
        rows, w = p[7], p[6][2]
        v = np.maximum(fo.speed_mps[rows], timing_fit.MIN_SPEED_MPS)
        ja = -(w / v) @ sens[fo.group_a[rows]] / w.sum()
        jb = (w / v) @ sens[fo.group_b[rows]] / w.sum()
        out[i, p[0] * k:(p[0] + 1) * k] += ja
        out[i, p[1] * k:(p[1] + 1) * k] += jb
    return out


def pool_pairs(fo, cluster_of_fid, min_plots):
    a, b, o, var_o, n, fid = fo.radar_a, fo.radar_b, fo.offset_s, fo.var_s2, fo.n_plots, fo.fid
    ok = np.isfinite(o) & np.isfinite(var_o) & (var_o > 0)
    row = np.flatnonzero(ok)
    a, b, o, var_o, n, fid = a[ok], b[ok], o[ok], var_o[ok], n[ok], fid[ok]
    if len(a) == 0:
        return []
    R = int(max(a.max(), b.max())) + 1
    out = []
    key = a * R + b
    order = np.argsort(key, kind="stable")
    key_s = key[order]
    starts = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for st, en in zip(starts, ends):
        idx = order[st:en]
        oi, vi, ni = o[idx], var_o[idx], n[idx]
        keep = mad_kept(oi, vi)
        oi, vi, ni, fi = oi[keep], vi[keep], ni[keep], fid[idx][keep]
        if len(oi) < MIN_PAIR_FRAGMENTS or ni.sum() < min_plots:
            continue
        w = 1.0 / vi
        mean = np.sum(w * oi) / w.sum()
        chi2 = np.sum(w * (oi - mean) ** 2) / (len(oi) - 1)
        out.append((a[idx[0]], b[idx[0]], mean, np.sqrt(max(chi2, 1.0) / w.sum()), ni.sum(), len(oi),
                    (cluster_of_fid[fi], oi, w), row[idx][keep]))
    return out
