"""The clock stage's pass over the plots: per (fragment, radar) power sums of time and along-track position.

Entry point: :func:`track_moments` (called by
:func:`pipeline.estimate.timing.clock_offsets`, and by a pooled run's days).
The sums are those ``sql/estimate/timing/group_moments.sql`` defines on a
table of points; here they are made block by block on the alignment's plot
blocks (:func:`pipeline.estimate.align_plots.plot_blocks`, in memory when the
alignment kept them) on its compute threads, with no table of points.
"""
from __future__ import annotations

import threading

import numpy as np

from pipeline import geodesy
from pipeline.estimate import align as align_mod, align_plots, timing_fit

MOMENT_COLUMNS = ("n", "t1", "t2", "t3", "t4", "t5", "t6", "s0", "s1", "s2", "s3", "ss")


def moment_columns(degree: int) -> tuple[str, ...]:
    """The columns of MOMENT_COLUMNS a fit of ``degree`` reads: n, t1..t(2 degree), s0..s(degree), ss."""
    if not 1 <= degree <= timing_fit.MAX_DEGREE:
        raise ValueError(f"degree must be in 1..{timing_fit.MAX_DEGREE}")
    return ("n", *(f"t{k}" for k in range(1, 2 * degree + 1)), *(f"s{k}" for k in range(degree + 1)), "ss")


def track_moments(con, network, biases, al, settings, bias_estimable, *, warm: bool = True,
                  degree: int = timing_fit.DEGREE) -> dict:
    """Per (fragment, radar) power sums of the along-track fit, columns as numpy arrays.

    Rows sorted by (fid, radar), groups of at least ``timing_fit.MAX_DEGREE +
    2`` plots: fid, radar, n, t1..t6 = sum u^k (u: the plot's time stamp minus
    its fragment's centre time, s), s0..s3 = sum along_m * u^k (m s^k), ss =
    sum along_m^2 (m^2); ``along_m`` the corrected plot's position along the
    fragment's mean line from its centre (fragment frame, m).  Only the
    columns a fit of ``degree`` reads (:func:`moment_columns`; the run's
    degree 2: t1..t4, s0..s2, three of the twelve products a plot fewer).
    Why sums: the fit models every radar's plots of a fragment as one motion
    shifted by the radar's clock offset, and needs only these
    (:mod:`timing_fit`).  The part
    of :func:`clock_offsets` that reads plots: one pass over the alignment's
    plot blocks (in memory when the alignment kept them), each block's sums
    made on the compute threads.  ``warm``: kept plots placed from the
    alignment's last placement state (:func:`align_plots.map_placed`; the
    final biases are a small step from its last pass's), False: anew.
    """
    columns = moment_columns(degree)
    used = al.g_used & bias_estimable[al.g_radar]
    sums = _along_sums(con, network, biases, al, settings, used, warm, degree)
    g = np.flatnonzero(used & (sums[0] >= timing_fit.MAX_DEGREE + 2))
    g = g[np.lexsort((al.g_radar[g], al.g_fid[g]))]
    out = {"fid": al.g_fid[g].astype(np.int32), "radar": al.g_radar[g].astype(np.int16),
           "n": sums[0, g].astype(np.int64)}
    out.update({name: sums[i, g] for i, name in enumerate(columns) if i})
    return out


def _along_sums(con, network, biases, al, settings, used, warm, degree) -> np.ndarray:
    """(C, G) sums of :func:`moment_columns` over the plots of each group (those ``used`` leaves out: not read)."""
    n_rows = len(moment_columns(degree))
    t_start = al.f_t_min.astype("datetime64[us]").astype(np.int64) * 1e-6
    t_centre_s = 0.5 * float(settings.fragment_s)
    basis = al.f_basis
    d_en = al.direction_en()
    centre_ecef = np.stack(geodesy.geodetic_to_ecef(al.f_centre[:, 0], al.f_centre[:, 1], al.f_centre[:, 2]), -1)
    # Along-track unit vector in ECEF, per fragment.
    d_ecef = d_en[:, :1] * basis[:, 0, :] + d_en[:, 1:] * basis[:, 1, :]
    # The plots come relative to their radar's site, so does each group's
    # centre: along_m = xyz . d - (centre - site) . d, the second term one per group.
    # (Rows gathered by np.take: numpy's fancy index of rows of a 2-D array costs 5-10x.)
    centre_rel = np.take(centre_ecef, al.g_fid, axis=0) - np.take(network.frames.ecef, al.g_radar, axis=0)
    g_dir = np.ascontiguousarray(np.take(d_ecef, al.g_fid, axis=0).T)
    # Per group: fragment start (s), along-track direction (3), centre's along offset (m), one table.
    per_group = np.vstack([t_start[al.g_fid], g_dir, np.einsum("gi,ig->g", centre_rel, g_dir)])
    G = len(al.g_fid)
    n_t = 2 * degree                                   # rows 1..n_t: u^k; then s u^k, k <= degree; then s^2
    accumulators = []
    lock = threading.Lock()
    local = threading.local()

    def reduce_block(gid, radar, xyz, t_s):
        # The plots of groups ``used`` leaves out (some, where placed anew) are
        # summed too, their sums not read: dropping them would cost a copy of every plot.
        # Kept plots (``radar`` one int) come in gid order, so their groups are
        # contiguous runs: whether any is used is asked per run, not per plot.
        kept = np.ndim(radar) == 0
        if kept:
            starts = np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]])
            groups = gid[starts]
            if not used[groups].any():
                return
        elif not used[gid].any():
            return
        acc = getattr(local, "acc", None)
        if acc is None:
            acc = local.acc = np.zeros((n_rows, G))
            with lock:
                accumulators.append(acc)
        if kept:
            # A group's values are repeated over its run (a gather per plot costs more),
            # the table's rows at once (6x faster than a repeat of each row).
            counts = np.diff(np.r_[starts, len(gid)])
            at_plot = np.repeat(per_group[:, groups], counts, axis=1)
        else:
            starts = None
            at_plot = np.take(per_group, gid, axis=1)
        # Row 0 (the count) is not summed from the plots: each group's count is its run's length.
        m = np.empty((n_rows, len(gid)))
        # u = (t - fragment start) - half its length: the first difference is
        # exact, the start plus 75 s would round to 0.2 us at 1.7e9 s.
        u = np.subtract(t_s, at_plot[0], out=m[1])
        u -= t_centre_s
        for i in range(2, n_t + 1):                   # u, u^2, ..., u^(2 degree)
            np.multiply(m[i - 1], u, out=m[i])
        s = np.multiply(at_plot[1], xyz[0], out=m[n_t + 1])
        for k in (1, 2):
            s += at_plot[1 + k] * xyz[k]
        s -= at_plot[4]
        for i in range(1, degree + 1):                # s u, ..., s u^degree
            np.multiply(s, m[i], out=m[n_t + 1 + i])
        np.multiply(s, s, out=m[-1])
        if starts is not None:
            acc[1:, groups] += np.add.reduceat(m[1:], starts, axis=1)
            acc[0, groups] += counts
            return
        lo, hi = int(gid.min()), int(gid.max()) + 1
        k = gid - lo
        part = acc[:, lo:hi]
        part[0] += np.bincount(k, minlength=hi - lo)
        for i in range(1, n_rows):
            part[i] += np.bincount(k, weights=m[i], minlength=hi - lo)

    for _ in align_plots.map_placed(reduce_block, con, align_mod.window_params(settings), settings, network, biases,
                                    al.g_radar, int(al.g_n.sum()), warm=warm, groups=used):
        pass
    sums = np.zeros((n_rows, G))
    for acc in accumulators:
        sums += acc
    return sums
