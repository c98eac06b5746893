"""The alignment's kept plots put in order: radar, then group (gid), each group's plots in stream order.

Entry point: :func:`sorted_plots` (made once a run by
:func:`pipeline.estimate.align_plots.kept_plots` from the batches DuckDB
returned).  The order is that of one stable sort on the group's rank; each
column is made whole, then gathered in it in (gid range, radar) pieces
(:func:`_gather_pieces`).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline.estimate.placement_cache import KeptPlots

# Plots a gid range gathered at once holds, about (see _gather_pieces): the
# stretch of the stream it reads, ~256 kB of a float64 column, stays in a
# core's L2 cache beside the other thread's.
GATHER_RANGE_ROWS = 32_768


def sorted_plots(params: dict, parts: list, g_radar: np.ndarray, threads: int = 2) -> KeptPlots:
    """The batches ``parts`` (gid int32, range_m, azimuth_deg, height_m, time_s arrays each) as one sorted copy.

    Each column's batches are let go once it is gathered; the gathers (random
    reads, GIL released) run on ``threads`` threads, as many columns at a time.
    """
    columns = [[p[i] for p in parts] for i in range(5)]
    parts.clear()
    gid = np.concatenate(columns[0]).astype(np.int32, copy=False) if columns[0] else np.zeros(0, np.int32)
    columns[0] = [gid]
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
    pieces = _gather_pieces(g_radar, by_radar, group_plots, n_radars, len(order))
    del gid

    def sorted_column(i: int) -> np.ndarray:
        # One batch (or gid, made whole above) is gathered from as it is, not copied first.
        col = (columns[i][0] if len(columns[i]) == 1 else np.concatenate(columns[i])) if columns[i] else np.zeros(0)
        columns[i] = None
        if col.dtype != np.int32:
            col = col.astype(float, copy=False)
        out = np.empty(len(order), col.dtype)
        for lo, hi in pieces:
            np.take(col, order[lo:hi], out=out[lo:hi])
        return out
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="radalign-sort") as pool:
        sorted_cols = list(pool.map(sorted_column, range(5)))
    return KeptPlots(params, *sorted_cols, radar_start=radar_start)


def _gather_pieces(g_radar: np.ndarray, by_radar: np.ndarray, group_plots: np.ndarray,
                   n_radars: int, n_plots: int) -> list[tuple[int, int]]:
    """(first, end) sorted rows of every (gid range, radar), the ranges in gid order, radars within.

    Gathered radar by radar, every radar's pass would read the whole stream
    (a twelfth of each cache line each time); gids are numbered window-major
    and the plots stream in time order (in a few runs: DuckDB's threads'),
    so the plots of a range of gids lie in a few short stretches of the
    stream, read once for all radars (24 h, one
    thread: 0.11 against 0.15 CPU s a column).  The pieces tile the sorted rows.
    """
    n_groups = len(g_radar)
    if n_groups == 0:
        return []
    # (radar, gid) of every rank, as one ascending key: a search finds where each range starts in each radar.
    key = g_radar[by_radar].astype(np.int64) * n_groups + by_radar
    n_ranges = max(1, -(-n_plots // GATHER_RANGE_ROWS))
    cuts = np.linspace(0, n_groups, n_ranges + 1).astype(np.int64)
    first_rank = np.searchsorted(key, np.arange(n_radars)[None, :] * n_groups + cuts[:, None])   # (ranges + 1, radars)
    group_start = np.r_[0, np.cumsum(group_plots[by_radar])]
    bounds = group_start[first_rank]
    return [(int(bounds[k, r]), int(bounds[k + 1, r])) for k in range(n_ranges) for r in range(n_radars)
            if bounds[k + 1, r] > bounds[k, r]]
