"""The clock stage's fast path against the previous computation, on a seeded simulation.

The previous computation: the along-track points of every plot
(``align.along_track_points``) summed by DuckDB (sql/estimate/timing/group_moments.sql),
then main's batched Gauss-Newton fit (tests/estimate/timing_fit_reference.py).
The library sums each plot block on the compute threads and fits all
fragments at once, each until its own step is below the tolerance.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from conftest import simulated_store
from pipeline import calibration
from pipeline.estimate import align as align_mod, align_plots, timing, timing_fit, timing_inverse, timing_sums
from pipeline.settings import RunSettings
from pipeline.store import sqlfiles
from pipeline.store.db import connect

sys.path.insert(0, str(Path(__file__).resolve().parent))
import timing_fit_reference  # noqa: E402  (the previous fit, kept for this comparison)

SIM = dict(seed=5, n_radars=8, hours=0.5)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clockfast")
    db = simulated_store(folder, SIM, "db.duckdb")
    settings = RunSettings()
    con = connect(db, read_only=True)
    out = calibration.calibrate(con, calibration.measured_network(con, settings), settings)
    yield con, out, settings, db
    con.close()


def _reference_moments(con, network, biases, al, settings, bias_estimable):
    masked = align_mod.Alignment(**{**al.__dict__, "g_used": al.g_used & bias_estimable[al.g_radar]})
    pts = align_mod.along_track_points(con, network, biases, masked, settings)
    con.register("track_points", pa.table(pts))
    try:
        return con.execute(sqlfiles.load("estimate/timing/group_moments"),
                           {"t_centre_s": 0.5 * float(settings.fragment_s),
                            "min_plots": timing_fit.MAX_DEGREE + 2}).fetchnumpy()
    finally:
        con.unregister("track_points")


def _clocks(calibrated):
    con, out, settings, _ = calibrated
    inc, R = out.increment, len(out.network)
    return timing.clock_offsets(con, out.network, out.biases, out.alignment, settings, inc.estimable,
                                fragment_range_offset_m=inc.fragment_range_offset_m,
                                bias_cov=inc.cov[:R * inc.k, :R * inc.k])


def test_block_sums_equal_the_sql_sums_of_the_along_track_points(calibrated):
    con, out, settings, _ = calibrated
    args = (con, out.network, out.biases, out.alignment, settings, out.increment.estimable)
    ref = _reference_moments(*args)
    # Every column (the cubic's), and the run's degree: only its columns, the same numbers.
    full, new = timing.track_moments(*args, warm=False, degree=3), timing.track_moments(*args, warm=False)
    assert set(full) - {"fid", "radar"} == set(timing_sums.MOMENT_COLUMNS)
    assert set(new) - {"fid", "radar"} == set(timing_sums.moment_columns(timing_fit.DEGREE))
    assert len(new["fid"]) > 500
    for name in new:
        assert np.array_equal(new[name], full[name]), name
    for name in ("fid", "radar", "n"):
        assert np.array_equal(np.asarray(full[name], np.int64), np.asarray(ref[name], np.int64)), name
    for name in timing_sums.MOMENT_COLUMNS[1:]:
        a, b = np.asarray(full[name]), np.asarray(ref[name], dtype=float)
        # Sums of the same products in another order: equal to rounding.
        scale = np.maximum(np.abs(b), 1e-9 * np.max(np.abs(b)))
        assert np.max(np.abs(a - b) / scale) < 1e-9, name


def test_clock_offsets_and_sigmas_equal_the_previous_computation(calibrated, monkeypatch):
    new = _clocks(calibrated)
    monkeypatch.setattr(timing, "track_moments", _reference_moments)
    monkeypatch.setattr(timing.timing_fit, "fit", timing_fit_reference.fit)
    ref = _clocks(calibrated)
    assert new.estimable.sum() == len(new.estimable) and np.array_equal(new.estimable, ref.estimable)
    assert new.n_groups_gated == ref.n_groups_gated
    assert np.max(np.abs(new.offset_s - ref.offset_s)) < 1e-6
    assert np.max(np.abs(new.sigma_s / ref.sigma_s - 1.0)) < 1e-3
    assert np.array_equal(new.pair_a, ref.pair_a) and np.array_equal(new.pair_b, ref.pair_b)
    assert np.array_equal(new.pair_n_fragments, ref.pair_n_fragments)
    assert np.max(np.abs(new.pair_offset_s - ref.pair_offset_s)) < 1e-6
    assert np.max(np.abs(new.pair_sigma_s / ref.pair_sigma_s - 1.0)) < 1e-3
    # What the run stored is the fast path's.
    assert np.array_equal(calibrated[1].timing.offset_s, new.offset_s)


def test_warm_placement_moves_the_clock_offsets_by_microseconds(calibrated, monkeypatch):
    """The clock pass placing the kept plots from the alignment's state, against placing them anew."""
    con, out, settings, _ = calibrated
    args = (con, out.network, out.biases, out.alignment, settings, out.increment.estimable)
    cached = align_plots.kept_plots(con, align_mod.window_params(settings), settings, out.alignment.g_radar,
                                    int(out.alignment.g_n.sum()))
    assert cached is not None and cached.stateful
    assert all(w is not None for w in cached.plan(out.network, out.biases))     # the warm path is taken
    warm, full = timing.track_moments(*args), timing.track_moments(*args, warm=False)
    for name in ("fid", "radar", "n", "t1", "t4"):
        assert np.array_equal(warm[name], full[name]), name
    # Along-track positions within 0.5 mm (s0: their sum per group); measured: means within 5 um.
    assert np.max(np.abs(warm["s0"] - full["s0"]) / full["n"]) < 5e-5
    warm_clocks = _clocks(calibrated)
    monkeypatch.setattr(timing, "track_moments", functools.partial(timing_sums.track_moments, warm=False))
    full_clocks = _clocks(calibrated)
    # 0.5 mm along track is ~2e-6 s at airliner speeds; measured here: 8e-10 s.
    assert np.max(np.abs(warm_clocks.offset_s - full_clocks.offset_s)) < 1e-7
    assert np.max(np.abs(warm_clocks.offset_s - full_clocks.offset_s)) > 0      # not the same path twice
    assert np.max(np.abs(warm_clocks.sigma_s / full_clocks.sigma_s - 1.0)) < 1e-4
    assert np.max(np.abs(warm_clocks.pair_offset_s - full_clocks.pair_offset_s)) < 1e-7


def test_streamed_plots_give_the_sums_of_the_kept_ones(calibrated, monkeypatch):
    """With no memory to keep plots, the clock pass streams them (placed anew) to the same sums."""
    con, out, settings, _ = calibrated
    args = (out.network, out.biases, out.alignment)
    kept = timing.track_moments(con, *args, settings, out.increment.estimable, warm=False)
    monkeypatch.delitem(align_plots._CACHE, con)         # put back after the test
    streamed = timing.track_moments(con, *args, dataclasses.replace(settings, plot_cache_mb=0),
                                    out.increment.estimable)
    assert con not in align_plots._CACHE
    assert len(kept["fid"]) > 500
    for name in ("fid", "radar", "n"):
        assert np.array_equal(streamed[name], kept[name]), name
    for name in timing_sums.moment_columns(timing_fit.DEGREE)[1:]:
        scale = np.maximum(np.abs(kept[name]), 1e-9 * np.max(np.abs(kept[name])))
        assert np.max(np.abs(streamed[name] - kept[name]) / scale) < 1e-9, name


def test_fit_per_fragment_equals_the_batched_reference(calibrated):
    """Fragment by fragment: same pairs, offsets within a tenth of the step tolerance per fragment."""
    con, out, settings, _ = calibrated
    mom = timing.track_moments(con, out.network, out.biases, out.alignment, settings, out.increment.estimable)
    g = timing._group_lookup(out.alignment, mom["fid"], mom["radar"], len(out.network))
    var = out.alignment.g_var_along[g]
    new, ref = timing_fit.fit(mom, var), timing_fit_reference.fit(mom, var)
    for name in ("fid", "radar_a", "radar_b", "n_plots", "group_a", "group_b"):
        assert np.array_equal(getattr(new, name), getattr(ref, name)), name
    assert new.n_groups_gated == ref.n_groups_gated
    assert np.max(np.abs(new.offset_s - ref.offset_s)) < timing_fit.GN_TOLERANCE_S
    assert np.max(np.abs(new.var_s2 / ref.var_s2 - 1.0)) < 1e-3
    assert np.max(np.abs(new.speed_mps / ref.speed_mps - 1.0)) < 1e-6


def test_small_inverses_equal_lapack_and_are_nan_where_not_positive_definite():
    """The fit's stacked inverses (cofactors for k <= 3, Gauss-Jordan above) against numpy's, per matrix."""
    rng = np.random.default_rng(3)
    for k in (1, 2, 3, 4):
        X = rng.normal(size=(40, k, k + 2)) * np.logspace(0, 4, k)[None, :, None]   # badly scaled, like sums of u^j
        H = X @ X.transpose(0, 2, 1)
        v = rng.normal(size=k)
        H[5] = -H[5]                                   # negative definite
        H[9] = np.diag(np.r_[1.0, -np.ones(k - 1)]) if k > 1 else -1.0 * np.eye(1)   # indefinite, invertible
        H[13] = np.outer(v, v) if k > 1 else 0.0       # singular
        H[17, 0, 0] = np.nan
        out = timing_inverse.stacked_inverse(H.copy())
        bad = np.zeros(len(H), bool)
        bad[[5, 9, 13, 17]] = True
        assert np.isnan(out[bad]).all(axis=(1, 2)).all(), k
        ref = np.linalg.inv(H[~bad])
        assert np.allclose(out[~bad], ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max()), k
        assert np.allclose(out[~bad], out[~bad].transpose(0, 2, 1), rtol=1e-12, atol=0), k


def test_result_tables_name_each_row_s_radars(calibrated):
    """The radar id columns (made by an Arrow take) name the radars of the rows' groups."""
    from pipeline import results
    _, out, _, _ = calibrated
    al, ids = out.alignment, np.array(out.network.radar_ids, dtype=object)
    tables = results.result_tables(7, out)
    assert tables["fragment_radar"].column("radar_id").to_pylist() == list(ids[al.g_radar])
    fid, ga, gb = align_mod.pairs(al)
    pairs = tables["alignment_pair"]
    assert len(fid) > 1000 and pairs.column("radar_a").type == pa.string()
    assert pairs.column("radar_a").to_pylist() == list(ids[al.g_radar[ga]])
    assert pairs.column("radar_b").to_pylist() == list(ids[al.g_radar[gb]])


# Modules a `radalign run` has no use for (the report, ASTERIX, Dask, the simulator, heavy extras).
NOT_ON_THE_RUN_PATH = ("pipeline.report", "pipeline.asterix", "pipeline.sim", "pipeline.jobs.backfill",
                       "pipeline.jobs.pool", "dask", "distributed", "matplotlib", "scipy.stats", "pyproj", "rich")


def test_a_run_imports_nothing_it_does_not_use(calibrated, tmp_path):
    """The whole `radalign run` command, lazy imports included (process start is part of its cost)."""
    db = tmp_path / "copy.duckdb"
    shutil.copy(calibrated[3], db)
    probe = (f"import json, sys\nfrom pipeline.cli import main\ncode = None\nsys.argv = ['radalign', 'run', '--db', {str(db)!r}]\n"
             f"try:\n    main()\nexcept SystemExit as exc:\n    code = exc.code\n"
             f"print(json.dumps([code, [m for m in {NOT_ON_THE_RUN_PATH!r} if m in sys.modules]]))")
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    code, found = json.loads(run.stdout.strip().splitlines()[-1])
    assert code in (0, None), run.stderr[-2000:]
    assert found == []


def test_fit_on_two_threads_equals_the_fit_on_one(calibrated, monkeypatch):
    """The fragments cut into parts of whole fragments, fitted at once: the same numbers, to the bit."""
    con, out, settings, _ = calibrated
    mom = timing.track_moments(con, out.network, out.biases, out.alignment, settings, out.increment.estimable)
    g = timing._group_lookup(out.alignment, mom["fid"], mom["radar"], len(out.network))
    var = out.alignment.g_var_along[g]
    # This half hour has a few thousand groups: the threshold lowered so that the cut is made.
    monkeypatch.setattr(timing_fit, "MIN_GROUPS_PER_THREAD", 100)
    rows = np.arange(len(mom["fid"]))
    fid = np.asarray(mom["fid"], np.int64)
    parts = timing_fit._split(rows, fid, 3)
    assert len(parts) == 3 and np.array_equal(np.concatenate(parts), rows)
    for a, b in zip(parts[:-1], parts[1:]):
        assert fid[a[-1]] < fid[b[0]]                      # no fragment is cut
    one, two = timing_fit.fit(mom, var, threads=1), timing_fit.fit(mom, var, threads=2)
    assert len(one.fid) > 1000 and one.n_groups_gated > 0    # the gate rounds refit parts too
    for name in ("fid", "radar_a", "radar_b", "offset_s", "var_s2", "n_plots", "group_a", "group_b",
                 "speed_mps", "n_groups_gated"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name


def _cluster_variance_loop(pairs, sel, A, w, Ni, x):
    """The previous timing._cluster_variance: every fragment's influence on every member, summed per aircraft."""
    G = Ni @ (A.T * w[None, :])
    fids, contrib = [], []
    for col, i in enumerate(sel):
        fi, oi, wi = pairs[i][6]
        e = oi - A[col] @ x
        contrib.append((wi * e / wi.sum())[:, None] * G[:, col][None, :])
        fids.append(fi)
    uniq, inv = np.unique(np.concatenate(fids), return_inverse=True)
    contrib = np.concatenate(contrib)
    S = np.stack([np.bincount(inv, weights=contrib[:, j], minlength=len(uniq)) for j in range(G.shape[0])], -1)
    return np.einsum("fi,fi->i", S, S) * (len(uniq) / max(len(uniq) - 1, 1))


def _fragment_offsets(calibrated):
    """The run's fragment offsets (no transponder shift), each fragment's aircraft cluster, its groups."""
    con, out, settings, _ = calibrated
    al, inc, R = out.alignment, out.increment, len(out.network)
    mom = timing.track_moments(con, out.network, out.biases, al, settings, inc.estimable)
    g = timing._group_lookup(al, mom["fid"], mom["radar"], R)
    _, cluster = np.unique(np.asarray(al.f_aircraft, dtype=str), return_inverse=True)
    return timing_fit.fit(mom, al.g_var_along[g]), cluster, g


def test_cluster_variance_equals_its_loop(calibrated):
    """The aircraft clusters' sums: per (aircraft, pair) first, then through G, against every fragment's row."""
    _, out, settings, _ = calibrated
    al, inc, R = out.alignment, out.increment, len(out.network)
    fo, cluster, g = _fragment_offsets(calibrated)
    pairs = timing._pool_pairs(fo, cluster, settings.min_time_plots)
    assert len(pairs) >= 20
    # The per-radar system as _per_radar makes it (every radar estimable here, mean-zero gauge).
    sel = list(range(len(pairs)))
    A = np.zeros((len(pairs), R))
    for row, p in enumerate(pairs):
        A[row, p[0]], A[row, p[1]] = 1.0, -1.0
    w = 1.0 / np.maximum(np.array([p[3] for p in pairs]), 1e-4) ** 2
    Ni = np.linalg.pinv(A.T @ (A * w[:, None]))
    x = Ni @ (A.T @ (w * np.array([p[2] for p in pairs])))
    new_v, old_v = timing._cluster_variance(pairs, sel, A, w, Ni, x), _cluster_variance_loop(pairs, sel, A, w, Ni, x)
    assert np.all(old_v > 0)
    np.testing.assert_allclose(new_v, old_v, rtol=1e-10)


def test_pooled_pairs_and_their_jacobians_equal_the_loop_over_pairs(calibrated):
    """Pairs pooled on one sort of all rows, Jacobians by bincounts: the previous loops' numbers."""
    import timing_pool_reference as ref
    _, out, settings, _ = calibrated
    al, inc, R = out.alignment, out.increment, len(out.network)
    fo, cluster, g = _fragment_offsets(calibrated)
    # A fragment offset made an outlier, so that the median/MAD rounds drop a row somewhere.
    outlier = np.flatnonzero(np.isfinite(fo.offset_s))[7]
    fo.offset_s[outlier] += 5.0
    new, old = timing._pool_pairs(fo, cluster, settings.min_time_plots), ref.pool_pairs(fo, cluster,
                                                                                       settings.min_time_plots)
    assert len(new) == len(old) >= 20
    assert not any(outlier in p[7] for p in new) and any(outlier in q[7] for q in ref.pool_pairs(
        dataclasses.replace(fo, offset_s=np.where(np.arange(len(fo.fid)) == outlier, fo.offset_s - 5.0,
                                                  fo.offset_s)), cluster, settings.min_time_plots))
    for p, q in zip(new, old):
        assert p[:6] == tuple(q[:6])
        for x, y in zip((*p[6], p[7]), (*q[6], q[7])):
            assert np.array_equal(x, y)
    k = inc.k
    sens = timing.bias_sensitivity_m(out.network, al, g, k)
    jn, jo = timing._pair_jacobians(new, fo, sens, R, k), ref.pair_jacobians(old, fo, sens, R, k)
    assert np.abs(jo).max() > 0
    np.testing.assert_allclose(jn, jo, rtol=1e-12, atol=1e-15 * np.abs(jo).max())


def test_group_lookup_finds_each_group_whether_or_not_the_alignment_s_groups_are_sorted(calibrated):
    """(fid, radar) -> group row: the run's groups come in (fid, radar) order (no sort made); the same
    groups shuffled (the sorting path) give the shuffled rows; absent pairs give -1."""
    _, out, _, _ = calibrated
    al, R = out.alignment, len(out.network)
    key = al.g_fid.astype(np.int64) * R + al.g_radar
    assert np.all(key[1:] > key[:-1])                      # the order the sort-free path relies on
    rng = np.random.default_rng(3)
    pick = rng.choice(len(key), size=500, replace=False)
    fid = np.r_[al.g_fid[pick], al.g_fid[pick[:5]]]
    radar = np.r_[al.g_radar[pick], np.full(5, R)]        # radar R does not exist: absent
    assert np.array_equal(timing._group_lookup(al, fid, radar, R + 1), np.r_[pick, np.full(5, -1)])
    perm = rng.permutation(len(key))
    shuffled = dataclasses.replace(al, g_fid=al.g_fid[perm], g_radar=al.g_radar[perm])
    found = timing._group_lookup(shuffled, fid, radar, R + 1)
    inverse = np.argsort(perm)
    assert np.array_equal(found, np.r_[inverse[pick], np.full(5, -1)])
