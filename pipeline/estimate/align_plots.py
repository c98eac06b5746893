"""The plots of the alignment's groups, and their per-group sums (method stage 2's hot loop).

Entry points: :func:`group_sums` (the per-(fragment, radar) moments of the
plots corrected by a set of biases) and :func:`plot_blocks` (the plots
themselves, block by block, for the clock stage).

Every iteration of a run aligns the same plots (those of ``frag_groups``)
corrected by other biases.  The first pass reads them from DuckDB
(``sql/estimate/align/plots.sql``) and, when they fit in
``RunSettings.plot_cache_mb``, keeps them in memory (first: that pass then
computes on them as the next passes do), ordered by radar, then group (gid), each group's plots in stream order: a
block of them then belongs to one radar (the geometry runs with the site's
constants as scalars, no per-plot look-ups) and its groups are contiguous
runs (the sums touch a few consecutive accumulator columns).
The cache belongs to the connection and is dropped when ``frag_groups`` is
formed again (:func:`forget`).  Larger sets are streamed on every pass.
"""
from __future__ import annotations

import queue
import threading
import weakref
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from pipeline.estimate.model import Biases, Network, corrected_ecef
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles

COMPUTE_THREADS = 2
# Plots per block of the in-memory pass: the temporaries of the geometry and
# refraction of one block (tens of arrays) stay in the CPU's cache.
BLOCK_ROWS = 32_768
_BYTES_PER_PLOT = 4 + 4 * 8             # gid int32; range, azimuth, height, time float64


@dataclass
class _Cached:
    """The plots of frag_groups for one set of bind parameters, ordered by radar, then gid."""

    params: dict
    gid: np.ndarray            # int32
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    height_m: np.ndarray
    time_s: np.ndarray         # s since 1970, the radar's own clock
    radar_start: np.ndarray    # (R + 1,) first row of each radar's plots, then the row count

    def blocks(self, rows: int) -> Iterator[tuple]:
        for radar in range(len(self.radar_start) - 1):
            for lo in range(int(self.radar_start[radar]), int(self.radar_start[radar + 1]), rows):
                s = slice(lo, min(lo + rows, int(self.radar_start[radar + 1])))
                yield (self.gid[s], radar, self.range_m[s], self.azimuth_deg[s], self.height_m[s],
                       self.time_s[s])


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def forget(con) -> None:
    """Drop the plots kept for ``con`` (frag_groups is being formed again)."""
    _CACHE.pop(con, None)


def _stream(con, params: dict, batch_rows: int):
    """Arrays (gid, range_m, azimuth_deg, height_m, time_s) per Arrow batch of frag_groups' plots.

    A background thread pulls the next batch from DuckDB (which releases the
    GIL while it scans and joins) while the caller computes on this one.
    """
    reader = con.sql(sqlfiles.load("estimate/align/plots"), params=params).to_arrow_reader(batch_rows)
    batches: queue.Queue = queue.Queue(maxsize=2)
    stop = threading.Event()

    def produce():
        try:
            for batch in reader:
                while not stop.is_set():
                    try:
                        batches.put(batch, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            batches.put(None)
        except BaseException as exc:      # handed to the consumer, raised there
            batches.put(exc)

    worker = threading.Thread(target=produce, name="radalign-plots", daemon=True)
    worker.start()
    try:
        while True:
            item = batches.get()
            if item is None:
                break
            if isinstance(item, BaseException):
                raise item
            yield tuple(_numpy_of(item.column(i)) for i in range(item.num_columns))
    finally:
        stop.set()
        worker.join()


def _numpy_of(column) -> np.ndarray:
    """A primitive Arrow column without nulls as a numpy view of its buffer (else ``to_numpy``).

    pyarrow's ``to_numpy`` imports pandas on its first call (most of a second
    at start-up) for columns that need none of it.
    """
    dtype = _NUMPY_OF_ARROW.get(str(column.type))
    if dtype is None or column.null_count:
        return column.to_numpy()
    return np.frombuffer(column.buffers()[1], dtype=dtype, count=len(column), offset=column.offset * dtype.itemsize)


_NUMPY_OF_ARROW = {"int32": np.dtype(np.int32), "int64": np.dtype(np.int64), "double": np.dtype(np.float64)}


def plot_blocks(con, params: dict, settings: RunSettings, g_radar: np.ndarray,
                n_plots: int) -> Iterator[tuple]:
    """(gid, radar, range_m, azimuth_deg, height_m, time_s) blocks of all plots of frag_groups.

    ``radar``: the radar index of every plot of the block, an int when they
    are all one radar's (kept plots: a block per radar's run of at most
    BLOCK_ROWS), else an int32 array (streamed plots).  From memory when they
    are kept for ``con`` with these ``params``.  Otherwise, when ``n_plots``
    fit in ``plot_cache_mb``, read whole and kept first (the first pass
    then computes on sorted blocks too, not on the streamed batches, whose
    radars and groups interleave), else streamed.
    """
    cached = _CACHE.get(con)
    if cached is None or cached.params != params:
        if n_plots * _BYTES_PER_PLOT > settings.plot_cache_mb * 2 ** 20:
            for gid, *rest in _stream(con, params, settings.batch_rows):
                yield (gid, g_radar[gid], *rest)
            return
        cached = _CACHE[con] = _sorted_cache(params, list(_stream(con, params, settings.batch_rows)), g_radar)
    yield from cached.blocks(BLOCK_ROWS)


def _sorted_cache(params: dict, parts: list, g_radar: np.ndarray) -> _Cached:
    """The streamed batches as one sorted copy; each column's batches are let go once it is copied."""
    columns = [[p[i] for p in parts] for i in range(5)]
    parts.clear()
    gid = np.concatenate(columns[0]).astype(np.int32) if columns[0] else np.zeros(0, np.int32)
    columns[0] = None
    # Each group's rank in (radar, gid) order; sorted stably on it, each
    # group's plots stay in stream order, so its sums add them in the same
    # order.  Stable as one plain sort of (rank, row) packed in an int64
    # (numpy's vectorised sort: a third cheaper than a stable argsort of int32;
    # rows < 2^32, far beyond plot_cache_mb).
    by_radar = np.argsort(g_radar, kind="stable")
    rank = np.empty(len(g_radar), np.int64)
    rank[by_radar] = np.arange(len(g_radar))
    order = rank[gid]
    order <<= 32
    order |= np.arange(len(gid), dtype=np.int64)
    order.sort()
    order &= 0xFFFFFFFF
    n_radars = int(g_radar.max()) + 1 if len(g_radar) else 0
    radar_start = np.cumsum(np.r_[0, np.bincount(g_radar[gid], minlength=n_radars)])
    sorted_cols = [gid[order]]
    del gid
    for i in range(1, 5):
        col = np.concatenate(columns[i]).astype(float, copy=False) if columns[i] else np.zeros(0)
        columns[i] = None
        sorted_cols.append(col[order])
        del col
    return _Cached(params, *sorted_cols, radar_start=radar_start)


def map_blocks(fn: Callable, blocks, progress: Callable[[int], None] | None = None) -> Iterator:
    """``fn(*block)`` for every block, on COMPUTE_THREADS threads; the results in block order.

    numpy releases the GIL in its array loops, so two blocks compute on two
    cores.  Bounded: at most one block waiting per thread, so memory stays flat.
    """
    pending: list[Future] = []
    with ThreadPoolExecutor(max_workers=COMPUTE_THREADS, thread_name_prefix="radalign-align") as pool:
        for block in blocks:
            if progress is not None:
                progress(len(block[0]))
            pending.append(pool.submit(fn, *block))
            while len(pending) > COMPUTE_THREADS:
                yield pending.pop(0).result()
        for f in pending:
            yield f.result()


def group_sums(con, params: dict, settings: RunSettings, network: Network, biases: Biases,
               g_radar: np.ndarray, n_plots: int,
               progress: Callable[[int], None] | None = None) -> np.ndarray:
    """(10, G) per-group sums of corrected ECEF relative to the group's radar site, and counts.

    Rows: x, y, z, xx, yy, zz, xy, xz, yz (m, m^2) and the plot count.
    Site-relative components (at most the coverage radius) keep the second
    moments exact to ~1e-4 m^2.  Blocks are reduced by :func:`map_blocks`
    threads (while DuckDB's scan thread feeds them on a streamed pass).
    Each thread adds into its own accumulator; they are
    summed at the end (sums of the same plots in another order differ only
    in the last bits).  A block touches a narrow gid range (plots stream in
    time order and gids are numbered window-major; kept ones are in gid
    order): the sums are made over that range only.
    """
    n_groups = len(g_radar)
    accumulators = []
    lock = threading.Lock()
    local = threading.local()

    def reduce_block(gid, radar, rng, az, alt, _time_s):
        acc = getattr(local, "acc", None)
        if acc is None:
            acc = local.acc = np.zeros((10, n_groups))
            with lock:
                accumulators.append(acc)
        x, y, z = corrected_ecef(network, biases, radar, rng, az, alt, relative=True)
        # A correction can leave a plot geometrically impossible (range shorter
        # than the height difference): it drops out of its group.
        ok = np.isfinite(x)
        if not ok.all():
            gid, x, y, z = gid[ok], x[ok], y[ok], z[ok]
        if gid.size == 0:
            return
        if np.all(gid[1:] >= gid[:-1]):
            _add_runs(acc, gid, x, y, z)
            return
        lo, hi = int(gid.min()), int(gid.max()) + 1
        g = gid - lo
        part = acc[:, lo:hi]
        for k, w in enumerate((x, y, z, x * x, y * y, z * z, x * y, x * z, y * z)):
            part[k] += np.bincount(g, weights=w, minlength=hi - lo)
        part[9] += np.bincount(g, minlength=hi - lo)

    for _ in map_blocks(reduce_block, plot_blocks(con, params, settings, g_radar, n_plots), progress):
        pass
    sums = np.zeros((10, n_groups))
    for acc in accumulators:
        sums += acc
    return sums


def _add_runs(acc: np.ndarray, gid: np.ndarray, x, y, z) -> None:
    """Add the moments of plots whose groups are contiguous runs (``gid`` sorted) into ``acc``.

    One ``reduceat`` over the nine products stacked (a third of the cost of
    nine weighted ``bincount`` calls, which scatter every plot).
    """
    starts = np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]])
    m = np.empty((9, len(gid)))
    m[0], m[1], m[2] = x, y, z
    for k, (a, b) in enumerate(((x, x), (y, y), (z, z), (x, y), (x, z), (y, z)), start=3):
        np.multiply(a, b, out=m[k])
    g = gid[starts]
    acc[:9, g] += np.add.reduceat(m, starts, axis=1)
    acc[9, g] += np.diff(np.r_[starts, len(gid)])
