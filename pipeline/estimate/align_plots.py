"""The plots of the alignment's groups, and their per-group sums (method stage 2's hot loop).

Entry points: :func:`group_sums` (the per-(fragment, radar) moments of the
plots corrected by a set of biases), :func:`plot_blocks` (the plots
themselves, block by block) and :func:`map_placed` (the corrected plots,
block by block, for the clock stage).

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
Beside the kept plots, each full placement leaves a state per plot (chord,
the excess's slope, the elevation's Newton offset): a later pass whose biases
moved little since places the plots from it, with no refraction integral and
no Newton step, or, for steps of degrees and hundreds of metres, one Newton
step (:meth:`_Cached.plan`; within 0.5 mm of a full placement).
"""
from __future__ import annotations

import queue
import threading
import weakref
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from pipeline.estimate.model import (Biases, Network, PlacementState, corrected_ecef, corrected_ecef_of_radar,
                                    refractivity_n0)
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles

COMPUTE_THREADS = 2
# Plots per block of the in-memory pass: the temporaries of the geometry and
# refraction of one block (tens of arrays) stay in the CPU's cache.
BLOCK_ROWS = 32_768
_BYTES_PER_PLOT = 4 + 4 * 8             # gid int32; range, azimuth, height, time float64
# The placement state (chord, excess slope, elevation offset), kept when it fits beside them.
_STATE_BYTES_PER_PLOT = 3 * 8
# A later pass places a radar's kept plots from the last full placement (no
# refraction integral) when its biases moved less than this since.
# Within WARM_*, with no Newton step either: what the plots then move from
# where a full placement puts them grows linearly with the steps (the
# elevation's Newton offset follows range and azimuth at first order): 0.04
# mm a 0.001 deg step and 0.012 mm a metre at 12-radar coverage
# (tests/estimate/test_align_fast.py holds it), so at most ~0.35 mm at these
# limits.  The iterations after the second move the biases by thousandths of
# a degree and metres.
WARM_AZIMUTH_STEP_DEG = 0.005
WARM_RANGE_STEP_M = 10.0
# Within NEWTON_*, with one Newton step from the old offset (the elevation as
# exact as a full placement's): what is left is the chord's, second order in
# its move and about proportional to N0 (0 without refraction): 0.19 mm a
# 400 m move at N0 = 315, 0.21 mm a kilometre at 30, up to 0.45 mm with 6 deg
# of azimuth besides (latitudes 0-75 deg).  So the range limit is
# NEWTON_RANGE_STEP_M at NEWTON_REFERENCE_N0, scaled by
# sqrt(NEWTON_REFERENCE_N0 / max(|N0|, 30)).  A second pass moves the biases
# by the injected ones (tenths of a degree to degrees, tens of metres to a kilometre).
NEWTON_AZIMUTH_STEP_DEG = 6.0
NEWTON_RANGE_STEP_M = 350.0
NEWTON_REFERENCE_N0 = 315.0
_NEWTON_N0_FLOOR = 30.0
# The excess of a 450 km chord grazing the sea is ~70 m at N0 = 315: what a
# step of N0 (estimated each iteration) moves a chord by, at most, per N-unit.
EXCESS_PER_N_UNIT_M = 0.3


@dataclass
class _Cached:
    """The plots of frag_groups for one set of bind parameters, ordered by radar, then gid.

    ``state``: what the last full placement of each radar's plots left
    (:class:`pipeline.estimate.model.PlacementState`), ``placed_with`` the
    (azimuth bias, range bias, range gain, N0, site frames, scale height) it was made with, per radar
    (None: none yet, or being replaced).
    """

    params: dict
    gid: np.ndarray            # int32
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    height_m: np.ndarray
    time_s: np.ndarray         # s since 1970, the radar's own clock
    radar_start: np.ndarray    # (R + 1,) first row of each radar's plots, then the row count
    state: PlacementState | None = None
    placed_with: list = field(default_factory=list)
    stateful: bool = True      # False: no memory for the state, every pass places the plots anew
    starts: dict = field(default_factory=dict)      # block's first row -> its run_starts

    def slices(self, rows: int) -> Iterator[tuple[int, slice]]:
        """(radar, rows) of every block of at most ``rows`` plots, each one radar's."""
        for radar in range(len(self.radar_start) - 1):
            for lo in range(int(self.radar_start[radar]), int(self.radar_start[radar + 1]), rows):
                yield radar, slice(lo, min(lo + rows, int(self.radar_start[radar + 1])))

    def blocks(self, rows: int) -> Iterator[tuple]:
        for radar, s in self.slices(rows):
            yield (self.gid[s], radar, self.range_m[s], self.azimuth_deg[s], self.height_m[s], self.time_s[s])

    def plan(self, network: Network, biases: Biases) -> list:
        """Per radar: (range bias, gain, N0, azimuth bias, newton) to place its plots from ``state`` with, or None: anew.

        From the state when, since it was made, the azimuth bias moved less
        than WARM_AZIMUTH_STEP_DEG and the chords less than WARM_RANGE_STEP_M
        (the slant range at any of its plots' ranges, and N0's step times
        EXCESS_PER_N_UNIT_M), or with a Newton step (``newton`` True) within
        the NEWTON_* limits, with the same sites and scale height.  The
        radars placed anew are marked as having no state until :meth:`commit`.
        """
        n = len(self.radar_start) - 1
        if not self.stateful:
            return [None] * n
        if self.state is None:
            self.state = PlacementState.empty(len(self.gid))
            self.placed_with = [None] * n
        n0 = refractivity_n0(network)
        scale = None if n0 == 0.0 else network.refraction.scale_height_m
        newton_range_m = NEWTON_RANGE_STEP_M * np.sqrt(NEWTON_REFERENCE_N0 / max(abs(n0), _NEWTON_N0_FLOOR))
        plan = []
        for r in range(n):
            old = self.placed_with[r]
            warm = None
            if old is not None and old[4] is network.frames and (old[3] == 0.0 or old[5] == scale) \
                    and (old[3] != 0.0 or n0 == 0.0):
                g_new, g_old = 1.0 + biases.range_gain[r], 1.0 + old[2]
                top = self.max_range_m(r)
                step = max(abs(old[1] / g_old - biases.range_m[r] / g_new),
                           abs((top - biases.range_m[r]) / g_new - (top - old[1]) / g_old))
                step += abs(n0 - old[3]) * EXCESS_PER_N_UNIT_M
                step_az = abs(biases.azimuth_deg[r] - old[0])
                if step_az <= WARM_AZIMUTH_STEP_DEG and step <= WARM_RANGE_STEP_M:
                    warm = (old[1], old[2], old[3], old[0], False)
                elif step_az <= NEWTON_AZIMUTH_STEP_DEG and step <= newton_range_m:
                    warm = (old[1], old[2], old[3], old[0], True)
            if warm is None:
                self.placed_with[r] = None
            plan.append(warm)
        return plan

    def commit(self, plan: list, network: Network, biases: Biases) -> None:
        """The radars placed anew under ``plan`` now have state, made with ``biases``."""
        if not self.stateful:
            return
        n0 = refractivity_n0(network)
        for r, warm in enumerate(plan):
            if warm is None:
                self.placed_with[r] = (float(biases.azimuth_deg[r]), float(biases.range_m[r]),
                                       float(biases.range_gain[r]), n0, network.frames,
                                       None if n0 == 0.0 else network.refraction.scale_height_m)

    def max_range_m(self, radar: int) -> float:
        lo, hi = int(self.radar_start[radar]), int(self.radar_start[radar + 1])
        return float(self.range_m[lo:hi].max()) if hi > lo else 0.0

    def place(self, radar: int, rows: slice, network: Network, biases: Biases, plan: list, *,
              relative: bool = False, out: np.ndarray | None = None):
        """Corrected ECEF (m) of the kept plots ``rows`` (one radar's), as :meth:`plan` decided.

        ``out`` ((3, N), with ``relative``): where the components are written.
        """
        return corrected_ecef_of_radar(network, biases, radar, self.range_m[rows], self.azimuth_deg[rows],
                                       self.height_m[rows], relative=relative,
                                       state=None if self.state is None else self.state[rows],
                                       reference=plan[radar], out=out)

    def run_starts(self, rows: slice) -> np.ndarray:
        """First row (in ``rows``) of each group's run of plots: the same on every pass."""
        starts = self.starts.get(rows.start)
        if starts is None:
            gid = self.gid[rows]
            starts = self.starts[rows.start] = np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]])
        return starts


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


_MEMO: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def forget(con) -> None:
    """Drop the plots and tables kept for ``con`` (frag_groups is being formed again)."""
    _CACHE.pop(con, None)
    _MEMO.pop(con, None)


def memo(con, key, make: Callable):
    """``make()``, made once per ``key`` for ``con`` until :func:`forget` (tables of frag_groups)."""
    kept = _MEMO.setdefault(con, {})
    if key not in kept:
        kept[key] = make()
    return kept[key]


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
    are kept (:func:`kept_plots`), else streamed.
    """
    cached = kept_plots(con, params, settings, g_radar, n_plots)
    if cached is None:
        for gid, *rest in _stream(con, params, settings.batch_rows):
            yield (gid, g_radar[gid], *rest)
        return
    yield from cached.blocks(BLOCK_ROWS)


def kept_plots(con, params: dict, settings: RunSettings, g_radar: np.ndarray, n_plots: int) -> _Cached | None:
    """The plots of frag_groups kept in memory for ``con`` with these ``params`` (None: too many, stream them).

    When none are kept yet and ``n_plots`` fit in ``plot_cache_mb``, read
    whole and kept first (the first pass then computes on sorted blocks too,
    not on the streamed batches, whose radars and groups interleave); with
    their placement state too when that fits beside them.
    """
    cached = _CACHE.get(con)
    if cached is None or cached.params != params:
        if n_plots * _BYTES_PER_PLOT > settings.plot_cache_mb * 2 ** 20:
            return None
        cached = _CACHE[con] = _sorted_cache(params, _read_all(con, params), g_radar)
        cached.stateful = n_plots * (_BYTES_PER_PLOT + _STATE_BYTES_PER_PLOT) <= settings.plot_cache_mb * 2 ** 20
    return cached


def _read_all(con, params: dict) -> list:
    """Arrays (gid, range_m, azimuth_deg, height_m, time_s) per Arrow batch of all frag_groups' plots at once.

    Materialised in one query: DuckDB then scans and joins on all its
    threads (a tenth less CPU than pulling the same batches one by one).
    """
    table = con.sql(sqlfiles.load("estimate/align/plots"), params=params).to_arrow_table()
    return [tuple(_numpy_of(b.column(i)) for i in range(b.num_columns)) for b in table.to_batches()]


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


def map_blocks(fn: Callable, blocks, progress: Callable[[int], None] | None = None,
               size: Callable[[tuple], int] = lambda block: len(block[0])) -> Iterator:
    """``fn(*block)`` for every block, on COMPUTE_THREADS threads; the results in block order.

    ``progress(size(block))`` is called as each block is handed out (plots).

    numpy releases the GIL in its array loops, so two blocks compute on two
    cores.  Bounded: at most one block waiting per thread, so memory stays flat.
    """
    pending: list[Future] = []
    with ThreadPoolExecutor(max_workers=COMPUTE_THREADS, thread_name_prefix="radalign-align") as pool:
        for block in blocks:
            if progress is not None:
                progress(size(block))
            pending.append(pool.submit(fn, *block))
            while len(pending) > COMPUTE_THREADS:
                yield pending.pop(0).result()
        for f in pending:
            yield f.result()


def map_placed(fn: Callable, con, params: dict, settings: RunSettings, network: Network, biases: Biases,
               g_radar: np.ndarray, n_plots: int, *, warm: bool = True,
               groups: np.ndarray | None = None) -> Iterator:
    """``fn(gid, radar, xyz, time_s)`` for every block of frag_groups' plots, on the compute threads; results in order.

    ``xyz`` (3, N): the plots corrected by ``biases``, ECEF relative to their site (m); ``radar`` as in
    :func:`plot_blocks`.  Kept plots placed as :func:`group_sums` places them (from the last full
    placement when the biases moved little since); ``warm`` False: all anew, the kept state untouched.
    ``groups`` (G,) bool: the kept plots placed from the state need only be those of these groups.
    """
    cached = kept_plots(con, params, settings, g_radar, n_plots)
    if cached is None:
        def place_streamed(gid, radar, rng, az, alt, time_s):
            return fn(gid, radar, np.stack(corrected_ecef(network, biases, radar, rng, az, alt, relative=True)),
                      time_s)
        yield from map_blocks(place_streamed, plot_blocks(con, params, settings, g_radar, n_plots))
        return
    plan = cached.plan(network, biases) if warm else None

    def place_kept(radar, rows):
        if groups is not None and plan is not None and plan[radar] is not None:
            keep = groups[cached.gid[rows]]
            if not keep.any():
                return None
            if not keep.all():
                # Read from the state, not written: a subset costs a gather, not a placement.
                rows = np.flatnonzero(keep) + rows.start
        xyz = np.empty((3, rows.size if isinstance(rows, np.ndarray) else rows.stop - rows.start))
        if plan is None:
            corrected_ecef_of_radar(network, biases, radar, cached.range_m[rows], cached.azimuth_deg[rows],
                                    cached.height_m[rows], relative=True, out=xyz)
        else:
            cached.place(radar, rows, network, biases, plan, relative=True, out=xyz)
        return fn(cached.gid[rows], radar, xyz, cached.time_s[rows])
    yield from map_blocks(place_kept, cached.slices(BLOCK_ROWS), size=lambda b: b[1].stop - b[1].start)
    if plan is not None:
        cached.commit(plan, network, biases)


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

    def accumulator():
        acc = getattr(local, "acc", None)
        if acc is None:
            acc = local.acc = np.zeros((10, n_groups))
            with lock:
                accumulators.append(acc)
        return acc

    def add(gid, x, y, z):
        acc = accumulator()
        # A correction can leave a plot geometrically impossible (range shorter
        # than the height difference): it drops out of its group.
        ok = np.isfinite(x)
        if not ok.all():
            gid, x, y, z = gid[ok], x[ok], y[ok], z[ok]
        if gid.size == 0:
            return
        if np.all(gid[1:] >= gid[:-1]):
            m = np.empty((9, len(gid)))
            m[0], m[1], m[2] = x, y, z
            _add_runs(acc, gid, m, np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]]))
            return
        lo, hi = int(gid.min()), int(gid.max()) + 1
        g = gid - lo
        part = acc[:, lo:hi]
        for k, w in enumerate((x, y, z, x * x, y * y, z * z, x * y, x * z, y * z)):
            part[k] += np.bincount(g, weights=w, minlength=hi - lo)
        part[9] += np.bincount(g, minlength=hi - lo)

    cached = kept_plots(con, params, settings, g_radar, n_plots)
    if cached is None:
        def reduce_block(gid, radar, rng, az, alt, _time_s):
            add(gid, *corrected_ecef(network, biases, radar, rng, az, alt, relative=True))
        for _ in map_blocks(reduce_block, plot_blocks(con, params, settings, g_radar, n_plots), progress):
            pass
    else:
        plan = cached.plan(network, biases)

        def reduce_kept(radar, rows):
            # The components placed straight into the first rows of the moments' buffer.
            m = np.empty((9, rows.stop - rows.start))
            cached.place(radar, rows, network, biases, plan, relative=True, out=m[:3])
            acc = accumulator()
            if np.isfinite(m[0]).all():
                _add_runs(acc, cached.gid[rows], m, cached.run_starts(rows))
            else:
                add(cached.gid[rows], *m[:3].copy())
        for _ in map_blocks(reduce_kept, cached.slices(BLOCK_ROWS), progress, size=lambda b: b[1].stop - b[1].start):
            pass
        cached.commit(plan, network, biases)
    sums = np.zeros((10, n_groups))
    for acc in accumulators:
        sums += acc
    return sums


def _add_runs(acc: np.ndarray, gid: np.ndarray, m: np.ndarray, starts: np.ndarray) -> None:
    """Add the moments of plots whose groups are contiguous runs (``gid`` sorted) into ``acc``.

    ``m`` (9, N): the plots' x, y, z in its first three rows (the rest is
    overwritten with their products); ``starts``: the first plot of each run.
    One ``reduceat`` over the nine products stacked (a third of the cost of
    nine weighted ``bincount`` calls, which scatter every plot).
    """
    x, y, z = m[0], m[1], m[2]
    for k, (a, b) in enumerate(((x, x), (y, y), (z, z), (x, y), (x, z), (y, z)), start=3):
        np.multiply(a, b, out=m[k])
    g = gid[starts]
    acc[:9, g] += np.add.reduceat(m, starts, axis=1)
    acc[9, g] += np.diff(np.r_[starts, len(gid)])
