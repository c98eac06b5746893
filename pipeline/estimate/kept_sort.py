"""The alignment's kept plots put in order: radar, then group (gid), each group's plots in stream order.

Entry point: :func:`sorted_plots` (made once a run by
:func:`pipeline.estimate.align_plots.kept_plots` from the batches DuckDB
returned).  The order is that of one stable sort on the group's rank; each
float column is scattered into it from the batches as they are (no whole
copy of the column first), and the sorted gids are each group repeated.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.estimate.placement_cache import KeptPlots


def sorted_plots(params: dict, parts: list, g_radar: np.ndarray, threads: int = 2) -> KeptPlots:
    """The batches ``parts`` (gid int32, range_m, azimuth_deg, height_m, time_s arrays each) as one sorted copy.

    Each column's batches are let go once it is scattered; the scatters
    (writes into a narrow gid range of each radar per batch, GIL released)
    run on ``threads`` threads, as many columns at a time.
    """
    columns = [[p[i] for p in parts] for i in range(5)]
    parts.clear()
    gid = np.concatenate(columns[0]).astype(np.int32, copy=False) if columns[0] else np.zeros(0, np.int32)
    columns[0] = None
    n_groups = len(g_radar)
    # Each group's rank in (radar, gid) order; sorted stably on it, each
    # group's plots stay in stream order, so its sums add them in the same
    # order.  Stable as one plain sort of (rank, row) packed in an int64
    # (numpy's vectorised sort: a third cheaper than a stable argsort of int32;
    # rows < 2^32, far beyond plot_cache_mb).  The rank is shifted before the
    # per-plot gather, not after: one pass over the plots fewer.
    by_radar = np.argsort(g_radar, kind="stable")
    rank = np.empty(n_groups, np.int64)
    rank[by_radar] = np.arange(n_groups, dtype=np.int64) << 32
    order = rank[gid]
    del rank
    order |= np.arange(len(gid), dtype=np.int64)
    order.sort()
    order &= 0xFFFFFFFF
    # Plots per group, then per radar: a count over gid, not a gather of every plot's radar.
    group_plots = np.bincount(gid, minlength=n_groups)
    n_radars = int(g_radar.max()) + 1 if n_groups else 0
    radar_start = np.r_[0, np.cumsum(np.bincount(g_radar, weights=group_plots, minlength=n_radars))].astype(np.int64)
    del gid
    # Each stream row's sorted row.  A column gathered by ``order`` would first be
    # made whole (a copy of every batch into fresh memory: 24 h, 0.2-0.4 CPU s of
    # the four float columns at load 7-8, and 24 MB of peak RSS); scattered by
    # ``dest``, a batch's plots (a stretch of time) go to a narrow gid range of
    # each radar, and nothing is copied twice.
    dest = np.empty(len(order), np.int64)
    dest[order] = np.arange(len(order), dtype=np.int64)
    del order
    batch_start = np.r_[0, np.cumsum([len(c) for c in columns[1]])].astype(np.int64)

    def sorted_column(i: int) -> np.ndarray:
        batches = columns[i]
        columns[i] = None
        out = np.empty(len(dest))
        for batch, lo, hi in zip(batches, batch_start[:-1], batch_start[1:]):
            out[dest[lo:hi]] = batch
        return out
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="radalign-sort") as pool:
        sorted_cols = list(pool.map(sorted_column, range(1, 5)))
    # The sorted gids: each rank's group, as many times as it has plots (no scatter).
    sorted_gid = np.repeat(by_radar.astype(np.int32), group_plots[by_radar])
    return KeptPlots(params, sorted_gid, *sorted_cols, radar_start=radar_start)
