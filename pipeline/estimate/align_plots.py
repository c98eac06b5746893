"""The plots of the alignment's groups, and their per-group sums (method stage 2's hot loop).

Entry points: :func:`group_sums` (the per-(fragment, radar) moments of the
plots corrected by a set of biases), :func:`plot_blocks` (the plots
themselves, block by block) and :func:`map_placed` (the corrected plots,
block by block, for the clock stage).

Every iteration of a run aligns the same plots (those of ``frag_groups``)
corrected by other biases.  The first pass reads them from DuckDB
(``sql/estimate/align/plots.sql``, or ``plots_geometric.sql`` when every plot
has its geometric height) and, when they fit in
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
step (:meth:`pipeline.estimate.placement_cache.KeptPlots.plan`; within 0.5 mm of a full placement).
"""
from __future__ import annotations

import queue
import threading
import weakref
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterator

import numpy as np

from pipeline.estimate import kept_sort
from pipeline.estimate.compute import COMPUTE_THREADS
from pipeline.estimate.model import Biases, Network, corrected_ecef, corrected_ecef_of_radar
from pipeline.estimate.placement_cache import STATE_BYTES_PER_PLOT as _STATE_BYTES_PER_PLOT, KeptPlots
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles

# Plots per block of the in-memory pass: the temporaries of the geometry and
# refraction of one block (tens of arrays) stay in the CPU's cache.
BLOCK_ROWS = 32_768
_BYTES_PER_PLOT = 4 + 4 * 8             # gid int32; range, azimuth, height, time float64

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
    reader = con.sql(_plots_sql(con, params), params=params).to_arrow_reader(batch_rows)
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


def _plots_sql(con, params: dict) -> str:
    """The query of frag_groups' plots: ``estimate/align/plots``, or ``plots_geometric`` when no plot lacks altitude_m.

    Whether one does is asked once per formed frag_groups (the store's column
    statistics answer most archives without reading a plot).
    """
    def pressure() -> bool:
        window = {"t_from": params["t_from"], "t_to": params["t_to"]}
        return bool(con.execute(sqlfiles.load("estimate/align/slice_kinds"), window).fetchall()[0][0])
    needs_model = memo(con, ("pressure", params["t_from"], params["t_to"]), pressure)
    return sqlfiles.load("estimate/align/plots" if needs_model else "estimate/align/plots_geometric")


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


def kept_plots(con, params: dict, settings: RunSettings, g_radar: np.ndarray, n_plots: int) -> KeptPlots | None:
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
    table = con.sql(_plots_sql(con, params), params=params).to_arrow_table()
    return [tuple(_numpy_of(b.column(i)) for i in range(b.num_columns)) for b in table.to_batches()]


def _sorted_cache(params: dict, parts: list, g_radar: np.ndarray) -> KeptPlots:
    """The streamed batches as one sorted copy (:func:`pipeline.estimate.kept_sort.sorted_plots`)."""
    return kept_sort.sorted_plots(params, parts, g_radar, COMPUTE_THREADS)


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
        # A Newton step's placement is the radar's new state: all its plots then.
        if groups is not None and plan is not None and plan[radar] is not None and not plan[radar][4]:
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
