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


def track_moments(con, network, biases, al, settings, bias_estimable, *, warm: bool = True) -> dict:
    """Per (fragment, radar) power sums of the along-track fit, columns as numpy arrays.

    Rows sorted by (fid, radar), groups of at least ``timing_fit.MAX_DEGREE +
    2`` plots: fid, radar, n, t1..t6 = sum u^k (u: the plot's time stamp minus
    its fragment's centre time, s), s0..s3 = sum along_m * u^k (m s^k), ss =
    sum along_m^2 (m^2); ``along_m`` the corrected plot's position along the
    fragment's mean line from its centre (fragment frame, m).  Why sums: the
    fit models every radar's plots of a fragment as one motion shifted by the
    radar's clock offset, and needs only these (:mod:`timing_fit`).  The part
    of :func:`clock_offsets` that reads plots: one pass over the alignment's
    plot blocks (in memory when the alignment kept them), each block's sums
    made on the compute threads.  ``warm``: kept plots placed from the
    alignment's last placement state (:func:`align_plots.map_placed`; the
    final biases are a small step from its last pass's), False: anew.
    """
    used = al.g_used & bias_estimable[al.g_radar]
    sums = _along_sums(con, network, biases, al, settings, used, warm)
    g = np.flatnonzero(used & (sums[0] >= timing_fit.MAX_DEGREE + 2))
    g = g[np.lexsort((al.g_radar[g], al.g_fid[g]))]
    out = {"fid": al.g_fid[g].astype(np.int32), "radar": al.g_radar[g].astype(np.int16),
           "n": sums[0, g].astype(np.int64)}
    out.update({name: sums[i, g] for i, name in enumerate(MOMENT_COLUMNS) if i})
    return out


def _along_sums(con, network, biases, al, settings, used, warm) -> np.ndarray:
    """(12, G) sums of MOMENT_COLUMNS over the plots of each group (those ``used`` leaves out: not to be read)."""
    t_start = al.f_t_min.astype("datetime64[us]").astype(np.int64) * 1e-6
    t_centre_s = 0.5 * float(settings.fragment_s)
    basis = al.f_basis
    d_en = al.direction_en()
    centre_ecef = np.stack(geodesy.geodetic_to_ecef(al.f_centre[:, 0], al.f_centre[:, 1], al.f_centre[:, 2]), -1)
    # Along-track unit vector in ECEF, per fragment.
    d_ecef = d_en[:, :1] * basis[:, 0, :] + d_en[:, 1:] * basis[:, 1, :]
    # The plots come relative to their radar's site, so does each group's
    # centre: along_m = xyz . d - (centre - site) . d, the second term one per group.
    centre_rel = centre_ecef[al.g_fid] - network.frames.ecef[al.g_radar]
    g_dir = np.ascontiguousarray(d_ecef[al.g_fid].T)
    g_offset = np.einsum("gi,ig->g", centre_rel, g_dir)
    g_t_start = t_start[al.g_fid]
    G = len(al.g_fid)
    accumulators = []
    lock = threading.Lock()
    local = threading.local()

    def reduce_block(gid, radar, xyz, t_s):
        # The plots of groups ``used`` leaves out (some, where placed anew) are
        # summed too, their sums not read: dropping them would cost a copy of every plot.
        if not used[gid].any():
            return
        acc = getattr(local, "acc", None)
        if acc is None:
            acc = local.acc = np.zeros((len(MOMENT_COLUMNS), G))
            with lock:
                accumulators.append(acc)
        if np.all(gid[1:] >= gid[:-1]):
            # Kept plots: one radar's block, its groups contiguous runs.  A
            # group's values are repeated over its run (a gather per plot costs more).
            starts = np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]])
            groups, counts = gid[starts], np.diff(np.r_[starts, len(gid)])

            def per_plot(values):
                return np.repeat(values[..., groups], counts, axis=-1)
        else:
            starts = None

            def per_plot(values):
                return values[..., gid]
        s = -per_plot(g_offset)
        d = per_plot(g_dir)
        for k in range(3):
            d[k] *= xyz[k]
            s += d[k]
        u = (t_s - per_plot(g_t_start)) - t_centre_s
        m = np.empty((len(MOMENT_COLUMNS), len(gid)))
        m[0] = 1.0
        m[1] = u
        for i in range(2, 7):                         # u, u^2, ..., u^6
            np.multiply(m[i - 1], u, out=m[i])
        m[7] = s
        for i in range(8, 11):                        # s, s u, s u^2, s u^3
            np.multiply(m[i - 1], u, out=m[i])
        np.multiply(s, s, out=m[11])
        if starts is not None:
            acc[:, groups] += np.add.reduceat(m, starts, axis=1)
            return
        lo, hi = int(gid.min()), int(gid.max()) + 1
        k = gid - lo
        part = acc[:, lo:hi]
        for i in range(len(MOMENT_COLUMNS)):
            part[i] += np.bincount(k, weights=m[i], minlength=hi - lo)

    for _ in align_plots.map_placed(reduce_block, con, align_mod.window_params(settings), settings, network, biases,
                                    al.g_radar, int(al.g_n.sum()), warm=warm, groups=used):
        pass
    sums = np.zeros((len(MOMENT_COLUMNS), G))
    for acc in accumulators:
        sums += acc
    return sums
