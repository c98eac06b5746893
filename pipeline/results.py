"""Result tables of one run: built as Arrow tables, written in one transaction.

Entry points: :func:`write_results` (or :func:`result_tables` then
:func:`insert_result_tables`, when computed elsewhere); :func:`bias_summary` reads a stored run
back as the terminal summary.  Column meanings are those of
``sql/store/schema/001_init.sql`` (and the README).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.estimate import align as align_mod
from pipeline.estimate import joint
from pipeline.store import sqlfiles
from pipeline.store.db import connect
from pipeline.store.query import format_rows


@dataclass
class RunOutput:
    """Everything a finished run stores, in radar index order where per radar."""

    network: object
    biases: object
    increment: object          # the last solver Increment (covariance, estimable, reasons)
    alignment: object          # the final Alignment
    timing: object             # TimeResult
    iterations: list[dict]
    converged: bool
    raw_y: np.ndarray | None = None   # (G,) cross-track coordinates on the uncorrected plots
    warnings: list[str] = field(default_factory=list)   # what the run did otherwise than asked (runs.warnings)
    adsb_residuals: object = None     # reference.AdsbResiduals of an ADS-B-referenced run (adsb_residual)


class _PandasNotHere:
    """A meta-path finder that refuses pandas while ``refusing`` (inside :func:`keep_pandas_out`)."""

    refusing = False

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if cls.refusing and (name == "pandas" or name.startswith("pandas.")):
            raise ModuleNotFoundError("pandas is kept out of this process", name=name)
        return None


def keep_pandas_out() -> None:
    """Let pyarrow settle on working without pandas, unless pandas is imported already.

    pyarrow looks for pandas (half a second of CPU to import) the first time
    it converts a numpy array and a Python sequence, and does not look again
    after it was not found; only ``to_pandas()`` asks once more (and then
    imports it, so that still works).  The ``radalign`` command's process
    never hands Arrow data to pandas; its ``run`` calls this (on a thread)
    before any result table is made.  The finder stays on ``sys.meta_path``,
    idle: taking it off while another thread imports could make that import
    skip the finder after it.
    """
    if "pandas" in sys.modules:
        return
    if _PandasNotHere not in sys.meta_path:
        sys.meta_path.insert(0, _PandasNotHere)
    _PandasNotHere.refusing = True
    try:
        pa.array(np.zeros(1))
        pa.array(["-"])
    finally:
        _PandasNotHere.refusing = False


def _labels(names, index) -> pa.Array:
    """``names[index]`` as an Arrow string column (null where the name is None).

    Its buffers are made by numpy from the few names: neither a Python string
    per row nor Arrow's ``take`` (which imports pyarrow.compute, a tenth of a
    second of a run's start-up).
    """
    index = np.asarray(index, dtype=np.int64)
    encoded = [b"" if n is None else str(n).encode("utf-8") for n in names]
    blob = np.frombuffer(b"".join(encoded) or b"-", dtype=np.uint8)
    lengths = np.array([len(b) for b in encoded], dtype=np.int64)
    starts = np.cumsum(lengths) - lengths
    is_none = np.array([n is None for n in names], dtype=bool)
    # int32 offsets: a result table's labels are far below 2 GB of text
    if len(names) and not is_none.any() and (lengths == lengths[0]).all():
        # names of one length (R01, R02, ...): rows of a (names, length) byte matrix
        width = int(lengths[0])
        offsets = np.arange(0, (len(index) + 1) * width, width, dtype=np.int32) if width else \
            np.zeros(len(index) + 1, np.int32)
        # One take of fixed-width byte strings: a third of the time of gathering matrix rows.
        data = blob[:len(names) * width].view(f"S{width}")[index] if width else np.zeros(0, np.uint8)
        return pa.Array.from_buffers(pa.string(), len(index), [None, pa.py_buffer(offsets), pa.py_buffer(data)])
    row_lengths = lengths.astype(np.int32)[index]
    offsets = np.zeros(len(index) + 1, dtype=np.int32)
    np.cumsum(row_lengths, out=offsets[1:])
    # Byte k of the column is byte k - offsets[row] of its row's name; only rows with bytes are
    # spread (a reason column is mostly null: its used rows).
    filled = np.flatnonzero(row_lengths)
    data = blob[np.arange(offsets[-1], dtype=np.int32)
                + np.repeat(starts.astype(np.int32)[index[filled]] - offsets[filled], row_lengths[filled])]
    null = is_none[index]
    validity = pa.py_buffer(np.packbits(~null, bitorder="little")) if null.any() else None
    return pa.Array.from_buffers(pa.string(), len(index), [validity, pa.py_buffer(offsets), pa.py_buffer(data)],
                                 null_count=int(null.sum()))


def _none_if_nan(values):
    arr = np.asarray(values, dtype=float)
    return pa.array(arr, mask=~np.isfinite(arr))


def bias_table(run_id: int, out: RunOutput) -> pa.Table:
    inc, b, net = out.increment, out.biases, out.network
    R = len(net)
    est = inc.estimable
    k = inc.k
    sig = np.sqrt(np.abs(np.diag(inc.cov))).reshape(R, k) if inc.cov.size else np.full((R, k), np.nan)
    nan = np.full(R, np.nan)
    return pa.table({
        "run_id": pa.array(np.full(R, run_id, np.int32)),
        "radar_id": pa.array(net.radar_ids),
        "azimuth_bias_deg": _none_if_nan(np.where(est, b.azimuth_deg, nan)),
        "azimuth_bias_sigma_deg": _none_if_nan(np.where(est, sig[:, 0], nan)),
        "range_bias_m": _none_if_nan(np.where(est, b.range_m, nan)),
        "range_bias_sigma_m": _none_if_nan(np.where(est, sig[:, 1], nan)),
        "range_gain": _none_if_nan(np.where(est & (k == 3), b.range_gain, nan)),
        "range_gain_sigma": _none_if_nan(np.where(est & (k == 3), sig[:, 2] if k == 3 else nan, nan)),
        "n_fragments": pa.array(inc.n_fragments.astype(np.int64)),
        "estimable": pa.array(est.astype(bool)),
        "reason": pa.array(list(inc.reason), pa.string()),
    })


def noise_table(run_id: int, out: RunOutput) -> pa.Table:
    nm, net = out.alignment.noise_model, out.network
    R = len(net)
    return pa.table({
        "run_id": pa.array(np.full(R, run_id, np.int32)),
        "radar_id": pa.array(net.radar_ids),
        "range_noise_m": _none_if_nan(np.where(nm.n_groups > 0, nm.range_noise_m, np.nan)),
        "azimuth_noise_deg": _none_if_nan(np.where(nm.n_groups > 0, nm.azimuth_noise_deg, np.nan)),
        "n_groups": pa.array(nm.n_groups.astype(np.int64)),
    })


def time_tables(run_id: int, out: RunOutput) -> tuple[pa.Table, pa.Table]:
    t, net = out.timing, out.network
    ids = np.array(net.radar_ids, dtype=object)
    R = len(net)
    radar = pa.table({
        "run_id": pa.array(np.full(R, run_id, np.int32)),
        "radar_id": pa.array(net.radar_ids),
        "time_offset_s": _none_if_nan(t.offset_s),
        "time_offset_sigma_s": _none_if_nan(t.sigma_s),
        "n_pairs": pa.array(t.n_pairs.astype(np.int32)),
        "estimable": pa.array(t.estimable.astype(bool)),
        "reason": pa.array(list(t.reason), pa.string()),
        "time_reference": pa.array([getattr(t, "time_reference", "mean-zero")] * R, pa.string()),
    })
    P = len(t.pair_a)
    pairs = pa.table({
        "run_id": pa.array(np.full(P, run_id, np.int32)),
        "radar_a": pa.array(list(ids[t.pair_a]) if P else [], pa.string()),
        "radar_b": pa.array(list(ids[t.pair_b]) if P else [], pa.string()),
        "time_offset_s": pa.array(t.pair_offset_s, pa.float64()),
        "time_offset_sigma_s": _none_if_nan(t.pair_sigma_s),
        "n_plots": pa.array(t.pair_n_plots, pa.int64()),
        "n_fragments": pa.array(t.pair_n_fragments, pa.int64()),
    })
    return radar, pairs


def fragment_tables(run_id: int, out: RunOutput) -> tuple[pa.Table, pa.Table, pa.Table]:
    al, net = out.alignment, out.network
    F, G = al.n_fragments, al.n_groups
    frag = pa.table({
        "run_id": pa.array(np.full(F, run_id, np.int32)),
        "fragment_id": pa.array(np.arange(F, dtype=np.int64)),
        "aircraft_id": pa.array(np.asarray(al.f_aircraft, dtype=object), pa.string()),   # no list between
        "start_time": pa.array(al.f_t_min),
        "end_time": pa.array(al.f_t_max),
        "centre_lat_deg": pa.array(al.f_centre[:, 0]),
        "centre_lon_deg": pa.array(al.f_centre[:, 1]),
        "centre_h_m": pa.array(al.f_centre[:, 2]),
        "heading_deg": _none_if_nan(np.where(al.f_n_used > 0, al.f_heading_deg, np.nan)),
        "cross_rms_m": _none_if_nan(np.where(al.f_n_used > 0, al.f_cross_rms, np.nan)),
        "length_m": _none_if_nan(np.where(al.f_n_used > 0, al.f_length, np.nan)),
        "n_radars": pa.array(al.f_n_radars.astype(np.int32)),
        "n_radars_used": pa.array(al.f_n_used.astype(np.int32)),
        "n_plots": pa.array(al.f_n_plots.astype(np.int64)),
        "used": pa.array(al.f_used.astype(bool)),
        "reason": _labels(align_mod.FRAGMENT_REASONS, al.f_reason_code),
    })
    fr = pa.table({
        "run_id": pa.array(np.full(G, run_id, np.int32)),
        "fragment_id": pa.array(al.g_fid.astype(np.int64)),
        "radar_id": _labels(net.radar_ids, al.g_radar),
        "n_plots": pa.array(al.g_n.astype(np.int64)),
        "centroid_range_m": pa.array(al.g_polar[:, 0]),
        "centroid_azimuth_deg": pa.array(al.g_polar[:, 1]),
        "centroid_h_m": pa.array(al.g_polar[:, 2]),
        "cross_m": pa.array(al.g_y),
        "cross_sigma_m": pa.array(al.g_sigma_y),
        "own_rms_m": pa.array(np.sqrt(al.g_own_var)),
        "expected_rms_m": pa.array(np.sqrt(al.g_expected_var * np.maximum(al.g_n - 2, 1) / np.maximum(al.g_n, 1))),
        "used": pa.array(al.g_used.astype(bool)),
        "reason": _labels(align_mod.GROUP_REASONS, al.g_reason_code),
    })
    fid, ga, gb = align_mod.pairs(al)
    raw = out.raw_y if out.raw_y is not None else al.g_y
    # Each component gathered on its own: one (P, 2) gather and two strided copies cost 7x more (24 h).
    normal_east, normal_north = (al.f_normal_en[:, k][fid] if len(fid) else np.zeros(0) for k in (0, 1))
    # Only what is per pair: the store's alignment_pair view derives the per-radar columns (d_var_m2,
    # n_a, n_b, both centroids, residual_m) from fragment_radar, to the bit of what a run computed.
    pairs = pa.table({
        "run_id": pa.array(np.full(len(fid), run_id, np.int32)),
        "fragment_id": pa.array(fid.astype(np.int64)),
        "radar_a": _labels(net.radar_ids, al.g_radar[ga]),
        "radar_b": _labels(net.radar_ids, al.g_radar[gb]),
        "d_m": pa.array(raw[ga] - raw[gb]),
        "normal_north": pa.array(normal_north),
        "normal_east": pa.array(normal_east),
    })
    return frag, fr, pairs


def iteration_table(run_id: int, out: RunOutput) -> pa.Table:
    its = out.iterations
    return pa.table({
        "run_id": pa.array([run_id] * len(its), pa.int32()),
        "iteration": pa.array([i["iteration"] for i in its], pa.int32()),
        "cost": pa.array([i["cost"] for i in its], pa.float64()),
        "residual_rms_m": pa.array([i["residual_rms_m"] for i in its], pa.float64()),
        "max_azimuth_step_deg": pa.array([i["max_azimuth_step_deg"] for i in its], pa.float64()),
        "max_range_step_m": pa.array([i["max_range_step_m"] for i in its], pa.float64()),
        "fragments_used": pa.array([i["fragments_used"] for i in its], pa.int64()),
        "fragment_radars_used": pa.array([i["fragment_radars_used"] for i in its], pa.int64()),
        "groups_not_finite": pa.array([i.get("groups_not_finite", 0) for i in its], pa.int64()),
        "damped_steps": pa.array([i.get("damped_steps", 0) for i in its], pa.int64()),
    })


def height_model_table(run_id: int, out: RunOutput) -> pa.Table:
    """The measurement model that placed the plots, one row per parameter.

    Values are the network's after the last solve (totals); a parameter the
    solve estimated has its standard error and source 'estimated'; one held
    near its setting by its prior has its (mostly prior) standard error and
    source 'prior'; the others are the settings' known values (sigma NULL,
    source 'setting'), as are the reference point and time of the gradients
    and rates (ref_lat_deg, ref_lon_deg deg; ref_time_s s since 1970).
    """
    net, inc = out.network, out.increment
    hm, refr = getattr(net, "height_model", None), getattr(net, "refraction", None)
    rows = []
    if hm is not None:
        rows += [(n, getattr(hm, n), joint.GLOBALS[n][0]) for n in joint.HEIGHT_GLOBALS]
        rows += [("ref_lat_deg", hm.ref_lat_deg, "deg"), ("ref_lon_deg", hm.ref_lon_deg, "deg"),
                 ("ref_time_s", hm.ref_time_s, "s")]
    rows += [("refractivity_n0", refr.n0 if refr else 0.0, "N-units"),
             ("refractivity_scale_height_m", refr.scale_height_m if refr else None, "m")]
    names = list(getattr(inc, "global_names", []) or [])
    sigma = [inc.global_sigma(r[0]) if r[0] in names else None for r in rows]
    return pa.table({
        "run_id": pa.array([run_id] * len(rows), pa.int32()),
        "parameter": [r[0] for r in rows], "value": pa.array([r[1] for r in rows], pa.float64()),
        "sigma": _none_if_nan([np.nan if v is None else v for v in sigma]), "unit": [r[2] for r in rows],
        "source": [joint.source_of(names, getattr(inc, "fixed_globals", {}) or {}, r[0]) for r in rows]})


def aircraft_offset_table(run_id: int, out: RunOutput) -> pa.Table:
    """Per aircraft of the last solve its estimated range offset (SSR transponder delay), m."""
    inc, al = out.increment, out.alignment
    ids = getattr(inc, "aircraft_ids", None)
    if ids is None:
        ids, off, sig = np.zeros(0, dtype=object), np.zeros(0), np.zeros(0)
    else:
        off, sig = inc.aircraft_offset_m, inc.aircraft_sigma_m
    # Fixed-width numpy strings: the counts are C sorts and searches, not a Python
    # loop per fragment and aircraft (a few hundredths of a second on 6 h).
    f_aircraft = np.asarray(al.f_aircraft, dtype=object)
    keys = np.where(f_aircraft == None, "", f_aircraft).astype(str) if len(f_aircraft) \
        else np.zeros(0, str)                                            # noqa: E711 (elementwise)
    uniq, counts = np.unique(keys[al.f_used] if al.n_fragments else keys, return_counts=True)
    id_text = np.asarray(ids, dtype=object).astype(str) if len(ids) else np.zeros(0, str)
    real = ~np.char.startswith(id_text, "#") if len(ids) else np.zeros(0, bool)
    at = np.minimum(np.searchsorted(uniq, id_text[real]), max(len(uniq) - 1, 0))
    n_frag = np.where(uniq[at] == id_text[real], counts[at], 0) if len(uniq) else np.zeros(int(real.sum()), int)
    return pa.table({
        "run_id": pa.array(np.full(int(real.sum()), run_id, np.int32)),
        "aircraft_id": pa.array(list(id_text[real]), pa.string()),
        "range_offset_m": pa.array(np.asarray(off, dtype=float)[real]),
        "range_offset_sigma_m": _none_if_nan(np.asarray(sig, dtype=float)[real]),
        "n_fragments": pa.array(n_frag.astype(np.int64)),
    })


def result_tables(run_id: int, out: RunOutput) -> dict[str, pa.Table]:
    """Every result table of the run by table name, in insertion order.

    Arrow tables pickle, so a Dask worker can compute them and the client
    (the store's one writer) insert them with :func:`insert_result_tables`.
    ``alignment_pair`` has the columns stored per pair (``STORED_AS``); the store's view of
    that name adds the per-radar ones.
    """
    frag, fr, pairs = fragment_tables(run_id, out)
    radar_t, pair_t = time_tables(run_id, out)
    extra = {}
    if out.adsb_residuals is not None:
        from pipeline.estimate import reference      # an ADS-B run's only (it imports scipy.sparse)
        extra["adsb_residual"] = reference.residual_table(run_id, out.adsb_residuals)
    return {"radar_bias": bias_table(run_id, out), "radar_noise": noise_table(run_id, out),
            "radar_time_offset": radar_t, "pair_time_offset": pair_t,
            "fragment": frag, "fragment_radar": fr, "alignment_pair": pairs,
            "run_iterations": iteration_table(run_id, out),
            "height_model": height_model_table(run_id, out),
            "aircraft_range_offset": aircraft_offset_table(run_id, out), **extra}


# The only tables insert_result_tables writes to (names are never taken from input).
RESULT_TABLES = ("radar_bias", "radar_noise", "radar_time_offset", "pair_time_offset",
                 "fragment", "fragment_radar", "alignment_pair", "run_iterations", "height_model",
                 "aircraft_range_offset", "adsb_residual")


# Result tables stored otherwise than under their name: the table and the columns kept
# (the view of the result table's name derives the others: sql/store/schema/010_*.sql).
STORED_AS = {"alignment_pair": ("alignment_pair_data", ("run_id", "fragment_id", "radar_a", "radar_b", "d_m",
                                                       "normal_north", "normal_east"))}


# Rows of a DuckDB row group (the storage's fixed default): an INSERT on several threads
# compresses and writes each row group its threads fill while it inserts, where on one thread
# every row group of the transaction is compressed at COMMIT, serially (24 h: 0.36 CPU s of
# the COMMIT's 0.48 moved onto two threads).  A table below one row group has no full row
# group to write and pays only the parallel scan of its Arrow table (6 h: +0.04 CPU s).
ROW_GROUP_ROWS = 122_880


def insert_result_tables(con: duckdb.DuckDBPyConnection, tables: dict[str, pa.Table],
                         threads: int | None = None) -> None:
    """Insert result tables built by :func:`result_tables` (the caller holds the transaction).

    ``threads``: DuckDB threads for the tables of at least ``ROW_GROUP_ROWS`` rows, the others
    inserted on one; the connection's own setting is restored afterwards.  None: every table
    on the connection's own setting.  The stored rows and their order are the same either way
    (DuckDB keeps the insertion order).
    """
    previous = con.execute("SELECT current_setting('threads')").fetchall()[0][0] if threads is not None else None
    try:
        for name, table in tables.items():
            if name not in RESULT_TABLES:
                raise ValueError(f"{name!r} is not a result table")
            target, columns = STORED_AS.get(name, (name, ("*",)))
            if threads is not None:
                con.execute("SET threads = ?", [threads if table.num_rows >= ROW_GROUP_ROWS else 1])
            con.register("result_rows", table)
            try:
                con.execute(f"INSERT INTO {target} BY NAME SELECT {', '.join(columns)} FROM result_rows")
            finally:
                con.unregister("result_rows")
    finally:
        if previous is not None:
            con.execute("SET threads = ?", [previous])


def write_results(con: duckdb.DuckDBPyConnection, run_id: int, out: RunOutput) -> None:
    """Insert every result table of the run (the caller holds the transaction)."""
    insert_result_tables(con, result_tables(run_id, out))


def bias_summary(db_path, run_id: int, con: duckdb.DuckDBPyConnection | None = None) -> str:
    """The run's biases and clock offsets as a text table.

    ``con``: a connection to the store already open (the run's last one), read
    through instead of opening the file again.
    """
    own = con is None
    if own:
        con = connect(db_path, read_only=True)
    try:
        rel = con.execute(sqlfiles.load("run/summary"), {"run_id": run_id})
        cols = [d[0] for d in rel.description]
        rows = rel.fetchall()
        status = con.execute(sqlfiles.load("run/status"), {"run_id": run_id}).fetchall()[0]
        left_out = con.execute(sqlfiles.load("run/left_out"), {"t_from": status[5], "t_to": status[6]}).fetchall()[0]
    finally:
        if own:
            con.close()
    head = (f"run {run_id}: {status[0]}, {status[1]} iterations, "
            f"{'converged' if status[2] else 'NOT converged'}, {status[3]} fragments used, {status[4]} plots\n")
    kinds = [f"{n} {what}" for n, what in zip(left_out, ("test-target", "simulated-target", "field-monitor",
                                                          "non-associable (no Mode S address)")) if n]
    if kinds:
        head += f"left out of fragments: {', '.join(kinds)} plots\n"
    return head + format_rows(cols, rows)
