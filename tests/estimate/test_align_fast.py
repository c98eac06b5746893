"""The fast alignment passes give the run the first forms gave it (within rounding).

A seeded simulation (8 radars, 0.5 h, an exponential atmosphere) is calibrated
twice: with the Newton chord and with the first fixed-point chord (the
reference kept in :mod:`pipeline.estimate.refraction`) patched back in; the
alignment groups' sums and the biases must agree far below their errors.
The group geometry, written out elementwise, against the einsum forms it
replaced (kept here as the reference).
"""
from __future__ import annotations

import contextlib
import dataclasses
import shutil

import numpy as np
import pytest

from conftest import simulated_store
from pipeline import run as run_mod
from pipeline.estimate import align, align_plots, heights, lines, model, placement_cache, refraction, solve_part
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.refraction import Refraction
from pipeline.estimate.measurement import height_model_of, refraction_of
from pipeline.settings import RunSettings
from pipeline.store import db as store
from pipeline.store import sqlfiles
from pipeline.store.sites import load_sites

SIM = dict(seed=11, n_radars=8, hours=0.5, n_aircraft_concurrent=80, refraction_n0=315.0)


@pytest.fixture(scope="module")
def store_db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("alignfast")
    db = simulated_store(folder, SIM, "radalign.duckdb")
    return db


def _reference_chord_and_slope(slant, h0, h1, radius, n0, scale_height_m):
    chord = refraction._reference_chord_from_slant_m(slant, h0, h1, radius, n0, scale_height_m)
    return chord, refraction._excess_m(chord, h0, h1, radius, n0, scale_height_m, slope=True)[1]


def _reference_chord(monkeypatch):
    for mod in (refraction, solve_part, model):
        monkeypatch.setattr(mod, "chord_from_slant_m", refraction._reference_chord_from_slant_m)
    monkeypatch.setattr(model, "chord_and_slope_m", _reference_chord_and_slope)


@contextlib.contextmanager
def _grouped(db):
    """(connection, network, settings, group columns, group radar) with frag_groups formed, read-only."""
    con = store.connect(db, read_only=True)
    try:
        settings = RunSettings()
        heights.register_sql(con, height_model_of(settings))
        net = Network(load_sites(con), refraction=refraction_of(settings))
        align.form_groups(con, settings)
        cols, g_radar = align.group_table(con, net)
        yield con, net, settings, cols, g_radar
    finally:
        con.close()


def _aligned(db, biases_of, passes=2):
    """(network, settings, group fid, group radar, sums of each pass, fragments) of ``passes`` passes."""
    with _grouped(db) as (con, net, settings, cols, g_radar):
        sums = [align_plots.group_sums(con, align.window_params(settings), settings, net, biases_of(len(net)),
                                       g_radar, int(cols["n_plots"].sum())) for _ in range(passes)]
        return net, settings, cols["fid"].astype(np.int64), g_radar, sums, align.fragment_table(con)


def _group_sums(db, biases_of):
    return _aligned(db, biases_of)[4]


def test_group_sums_match_the_reference_chord(store_db, monkeypatch):
    """Streamed-and-kept and kept passes, Newton chord vs fixed point: centroids within 1e-4 m."""
    def biases_of(n):
        rng = np.random.default_rng(5)
        return Biases(rng.uniform(-0.3, 0.3, n), rng.uniform(-200.0, 200.0, n), rng.uniform(-1e-4, 1e-4, n))
    fast = _group_sums(store_db, biases_of)
    _reference_chord(monkeypatch)
    ref = _group_sums(store_db, biases_of)
    for f, r in zip(fast, ref):
        n = r[9]
        assert n.sum() > 2e4 and np.array_equal(f[9], n)
        np.testing.assert_allclose(f[:3] / n, r[:3] / n, rtol=0, atol=1e-4)
        # Second moments about the centroid (cross-track scatter is tens of metres).
        cf = f[3:6] / n - (f[:3] / n) ** 2
        cr = r[3:6] / n - (r[:3] / n) ** 2
        np.testing.assert_allclose(cf, cr, rtol=1e-9, atol=0.05)


def test_run_biases_match_the_reference_chord(store_db, tmp_path, monkeypatch):
    outs = []
    for patch in (False, True):
        if patch:
            _reference_chord(monkeypatch)
        db = tmp_path / f"run{int(patch)}.duckdb"
        shutil.copy(store_db, db)
        res = run_mod.run(db, RunSettings())
        assert res.status == "success"
        outs.append(res.output)
    fast, ref = outs
    assert np.all(fast.increment.estimable == ref.increment.estimable) and fast.increment.estimable.sum() >= 6
    np.testing.assert_allclose(fast.biases.azimuth_deg, ref.biases.azimuth_deg, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.biases.range_m, ref.biases.range_m, rtol=0, atol=1e-3)
    np.testing.assert_allclose(fast.biases.range_gain, ref.biases.range_gain, rtol=0, atol=1e-9)
    assert np.ptp(ref.biases.range_m) > 1.0                     # biases that are not trivially zero


def _reference_geometry(network, g_fid, g_radar, sums):
    """The einsum forms of group_moments and group_geometry before this pass (en, cov, radial, polar)."""
    g_n = sums[9].astype(np.int64)
    n = np.maximum(g_n, 1).astype(float)
    m = sums[0:3].T / n[:, None]
    c = [sums[3] / n - m[:, 0] ** 2, sums[4] / n - m[:, 1] ** 2, sums[5] / n - m[:, 2] ** 2,
         sums[6] / n - m[:, 0] * m[:, 1], sums[7] / n - m[:, 0] * m[:, 2], sums[8] / n - m[:, 1] * m[:, 2]]
    cov3 = np.stack([np.stack([c[0], c[3], c[4]], -1), np.stack([c[3], c[1], c[5]], -1),
                     np.stack([c[4], c[5], c[2]], -1)], -2)
    ecef = network.frames.ecef[g_radar] + m
    frames = lines.fragment_frames(g_fid, g_n, ecef, int(g_fid.max()) + 1)
    horizontal = frames.basis[:, :2, :][g_fid]
    en = np.einsum("gij,gj->gi", horizontal, ecef - frames.ecef[g_fid])
    cov = np.einsum("gij,gjk,glk->gil", horizontal, cov3, horizontal)
    site_en = np.einsum("gij,gj->gi", horizontal, network.frames.ecef[g_radar] - frames.ecef[g_fid])
    radial = en - site_en
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1), 1.0)[:, None]
    d = ecef - network.frames.ecef[g_radar]
    de = np.einsum("gi,gi->g", d, network.frames.east[g_radar])
    dn = np.einsum("gi,gi->g", d, network.frames.north[g_radar])
    polar = np.stack([np.linalg.norm(d, axis=1), np.mod(np.degrees(np.arctan2(de, dn)), 360.0)], -1)
    return ecef, en, cov, radial, polar


def test_group_geometry_matches_the_einsum_forms(store_db):
    def biases_of(n):
        rng = np.random.default_rng(4)
        return Biases(rng.uniform(-0.3, 0.3, n), rng.uniform(-150.0, 150.0, n), np.zeros(n))
    net, _, g_fid, g_radar, (sums,), _ = _aligned(store_db, biases_of, passes=1)
    ref_ecef, ref_en, ref_cov, ref_radial, ref_polar = _reference_geometry(net, g_fid, g_radar, sums)
    g_n, g_ecef, g_cov = lines.group_moments(net, g_radar, sums)
    frames = lines.fragment_frames(g_fid, g_n, g_ecef, int(g_fid.max()) + 1)
    groups = lines.group_geometry(net, g_fid, g_radar, g_n, g_ecef, g_cov, frames)
    assert len(g_n) > 2000 and np.ptp(ref_en) > 1e4          # groups spread over kilometres
    np.testing.assert_array_equal(groups.ecef, ref_ecef)
    np.testing.assert_allclose(groups.en, ref_en, rtol=0, atol=1e-7)
    np.testing.assert_allclose(groups.cov, ref_cov, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(groups.radial, ref_radial, rtol=0, atol=1e-12)
    np.testing.assert_allclose(groups.polar[:, 0], ref_polar[:, 0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(groups.polar[:, 1], ref_polar[:, 1], rtol=0, atol=1e-10)
    # The own line and its gate statistic follow the covariance.
    ref_var, _ = lines.own_line(ref_cov)
    np.testing.assert_allclose(groups.own_var, ref_var, rtol=1e-7, atol=1e-6)
    # The site-relative centroids assemble passes: the same geometry, without the site's rounding.
    *moments, site_rel = lines.group_moments(net, g_radar, sums, site_relative=True)
    rel = lines.group_geometry(net, g_fid, g_radar, *moments, frames, site_rel)
    np.testing.assert_array_equal(rel.en, groups.en)
    np.testing.assert_allclose(rel.radial, groups.radial, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rel.polar, groups.polar, rtol=0, atol=1e-8)
    np.testing.assert_allclose(site_rel.T, groups.ecef - net.frames.ecef[g_radar], rtol=0, atol=1e-8)



def test_group_geometry_in_blocks_on_threads_is_the_whole_at_once(store_db, monkeypatch):
    """Blocks of groups on two threads (the covariance given or formed from the sums in them) give, bit for bit,
    what one block of all gives (each group's own)."""
    def biases_of(n):
        rng = np.random.default_rng(6)
        return Biases(rng.uniform(-0.3, 0.3, n), rng.uniform(-150.0, 150.0, n), np.zeros(n))
    net, _, g_fid, g_radar, (sums,), _ = _aligned(store_db, biases_of, passes=1)
    *moments, site_rel = lines.group_moments(net, g_radar, sums, site_relative=True)
    frames = lines.fragment_frames(g_fid, moments[0], moments[1], int(g_fid.max()) + 1)
    monkeypatch.setattr(lines, "GEOMETRY_BLOCK", len(g_fid) + 1)
    whole = lines.group_geometry(net, g_fid, g_radar, *moments, frames, site_rel)
    monkeypatch.setattr(lines, "GEOMETRY_BLOCK", 157)            # blocks of odd sizes, the last one short
    assert len(g_fid) > 10 * 157 and len(g_fid) % 157
    blocked = lines.group_geometry(net, g_fid, g_radar, *moments, frames, site_rel)
    # The covariance left as its sums, formed block by block (what assemble passes).
    *deferred, _ = lines.group_moments(net, g_radar, sums, site_relative=True, deferred=True)
    assert isinstance(deferred[2], lines.CovarianceSums)
    from_sums = lines.group_geometry(net, g_fid, g_radar, *deferred, frames, site_rel)
    for name in ("en", "cov", "own_var", "own_normal", "radial", "polar"):
        np.testing.assert_array_equal(getattr(blocked, name), getattr(whole, name), err_msg=name)
        np.testing.assert_array_equal(getattr(from_sums, name), getattr(whole, name), err_msg=name)
    assert np.ptp(whole.polar[:, 0]) > 1e4 and np.all(np.isfinite(whole.cov))


def _reference_cross_track(groups, mean, model, projected):
    """lines.cross_track and NoiseModel.variance_along before the shared scales and row gathers."""
    fid, en, w, wsum = groups.fid, groups.en, mean.weight, mean.weight_sum
    n_frag = len(wsum)
    nf, df = mean.normal_en[fid], mean.direction_en[fid]
    ground, dg_dr = projected

    def variance_along(v):
        vr = v[:, 0] * groups.radial[:, 0] + v[:, 1] * groups.radial[:, 1]
        vt2 = np.maximum(1.0 - vr * vr, 0.0)
        sr = model.range_noise_m[groups.radar] * dg_dr
        sa = np.radians(model.azimuth_noise_deg[groups.radar]) * ground
        return sr * sr * vr * vr + sa * sa * vt2
    g_y = en[:, 0] * nf[:, 0] + en[:, 1] * nf[:, 1]
    var_cross, var_along = variance_along(nf), variance_along(df)
    c_bar = np.stack([np.bincount(fid, weights=w * en[:, k], minlength=n_frag) for k in range(2)], -1) \
        / wsum[:, None]
    rel = en - c_bar[fid]
    along = rel[:, 0] * df[:, 0] + rel[:, 1] * df[:, 1]
    var_perp_f = np.bincount(fid, weights=w * var_cross, minlength=n_frag) / wsum
    var_heading = var_perp_f / (wsum * np.maximum(mean.var_along, 1.0))
    g_sigma_y = np.sqrt(var_cross / np.maximum(groups.n, 1) + along ** 2 * var_heading[fid])
    return variance_along(groups.own_normal), (g_y, g_sigma_y, var_along)


def test_cross_track_with_shared_noise_scales_is_the_reference(store_db):
    """The cross-track coordinates, their sigmas and the noise variances: the earlier forms' bits."""
    def biases_of(n):
        rng = np.random.default_rng(8)
        return Biases(rng.uniform(-0.2, 0.2, n), rng.uniform(-100.0, 100.0, n), np.zeros(n))
    net, settings, g_fid, g_radar, (sums,), _ = _aligned(store_db, biases_of, passes=1)
    n_frag = int(g_fid.max()) + 1
    *moments, site_rel = lines.group_moments(net, g_radar, sums, site_relative=True)
    frames = lines.fragment_frames(g_fid, moments[0], moments[1], n_frag)
    groups = lines.group_geometry(net, g_fid, g_radar, *moments, frames, site_rel)
    model, projected = align._fit_noise(groups, net, settings)
    assert model.n_groups.min() > 0 and np.ptp(model.range_noise_m) > 1.0     # fitted, per radar
    mean = lines.mean_lines(groups, groups.n >= settings.min_plots_per_radar, n_frag)
    ref_own, ref = _reference_cross_track(groups, mean, model, projected)
    scales = model.ground_scales(groups.radar, projected)
    own = model.variance_along(groups.radar, groups.own_normal, groups.radial, groups.polar[:, 0],
                               groups.polar[:, 2], projected, scales)
    np.testing.assert_array_equal(own, ref_own)
    for got in (lines.cross_track(groups, mean, model, projected, scales),
                lines.cross_track(groups, mean, model, projected), lines.cross_track(groups, mean, model)):
        for g, r in zip(got, ref):
            np.testing.assert_array_equal(g, r)
    assert np.ptp(ref[0]) > 100.0 and np.all(ref[1] > 0)

def test_later_passes_place_the_kept_plots_as_a_full_placement(store_db):
    """Placed from the last full placement (small steps; degrees and hundreds of metres with a Newton
    step) or anew (larger steps, a new height model): within 0.5 mm of the general path (bias
    correction, refraction chord, Newton elevation) per plot."""
    with _grouped(store_db) as (con, net, settings, cols, g_radar):
        params, n_plots = align.window_params(settings), int(cols["n_plots"].sum())
        kept = align_plots.kept_plots(con, params, settings, g_radar, n_plots)
        R = len(net)
        rng = np.random.default_rng(9)
        first = Biases(rng.uniform(-2.0, 2.0, R), rng.uniform(-500.0, 500.0, R), rng.uniform(-1e-4, 1e-4, R))
        # At the limits of a placement from the state, and each radar's step signed at random.
        sign = rng.choice([-1.0, 1.0], (3, R))
        small = Biases(first.azimuth_deg + sign[0] * placement_cache.WARM_AZIMUTH_STEP_DEG * 0.999,
                       first.range_m + sign[1] * placement_cache.WARM_RANGE_STEP_M * 0.4,
                       first.range_gain + sign[2] * placement_cache.WARM_RANGE_STEP_M * 0.3 / kept.range_m.max())
        large = Biases(small.azimuth_deg + 1.2 * placement_cache.NEWTON_AZIMUTH_STEP_DEG, small.range_m - 200.0,
                       small.range_gain)

        def check(biases, warm, atol_m, newton=None):
            plan = kept.plan(net, biases)
            assert all((p is not None) == warm for p in plan)
            assert newton is None or all(p[4] == newton for p in plan)
            worst = 0.0
            for radar, rows in kept.slices(align_plots.BLOCK_ROWS):
                got = kept.place(radar, rows, net, biases, plan, relative=True)
                # The general path: per-plot radar indices, mod 360, the tangent Euler radius.
                want = model.corrected_ecef(net, biases, np.full(rows.stop - rows.start, radar), kept.range_m[rows],
                                            kept.azimuth_deg[rows], kept.height_m[rows], relative=True)
                worst = max(worst, float(np.max(np.sqrt(sum((g - w) ** 2 for g, w in zip(got, want))))))
            kept.commit(plan, net, biases)
            assert worst < atol_m
            return worst

        check(first, warm=False, atol_m=1e-6)
        # N0 estimated each iteration moves too: the chord follows it (the excess is N0 times a function).
        n0 = net.refraction.n0
        net.refraction = Refraction(n0 - 0.25 * placement_cache.WARM_RANGE_STEP_M / placement_cache.EXCESS_PER_N_UNIT_M,
                                    net.refraction.scale_height_m)
        assert 1e-6 < check(small, warm=True, atol_m=5e-4, newton=False)  # not trivially the same placement
        check(large, warm=False, atol_m=1e-6)
        assert check(large, warm=True, atol_m=1e-6) < 1e-6        # unchanged biases: the same plots
        # Degrees and hundreds of metres (a second pass's steps): from the state with a Newton step.
        newton_m = placement_cache.NEWTON_RANGE_STEP_M * np.sqrt(
            placement_cache.NEWTON_REFERENCE_N0 / max(abs(net.refraction.n0), placement_cache._NEWTON_N0_FLOOR))
        assert newton_m < 0.5 * kept.range_m.max()
        far = Biases(large.azimuth_deg + sign[0] * placement_cache.NEWTON_AZIMUTH_STEP_DEG * 0.999,
                     large.range_m + sign[1] * newton_m * 0.6,
                     large.range_gain + sign[2] * newton_m * 0.35 / kept.range_m.max())
        assert 1e-5 < check(far, warm=True, atol_m=5e-4, newton=True)
        # That placement is the new state: the next, small steps are taken from it without a Newton step.
        after = Biases(far.azimuth_deg + sign[0] * placement_cache.WARM_AZIMUTH_STEP_DEG * 0.999,
                       far.range_m + sign[1] * placement_cache.WARM_RANGE_STEP_M * 0.9, far.range_gain)
        assert 1e-6 < check(after, warm=True, atol_m=5e-4, newton=False)
        # Beyond the limits: anew.
        beyond = Biases(after.azimuth_deg + 1.01 * placement_cache.NEWTON_AZIMUTH_STEP_DEG, far.range_m, far.range_gain)
        check(beyond, warm=False, atol_m=1e-6)
        # N0 estimated near 0 (an archive without refraction): the chord's error shrinks with it, a kilometre's move.
        state_n0 = net.refraction.n0
        net.refraction = Refraction(5.0, net.refraction.scale_height_m)
        newton_m = placement_cache.NEWTON_RANGE_STEP_M * np.sqrt(placement_cache.NEWTON_REFERENCE_N0
                                                             / placement_cache._NEWTON_N0_FLOOR)
        room_m = newton_m - (state_n0 - 5.0) * placement_cache.EXCESS_PER_N_UNIT_M
        assert room_m > 900.0
        assert 1e-5 < check(Biases(beyond.azimuth_deg - sign[0] * placement_cache.NEWTON_AZIMUTH_STEP_DEG * 0.999,
                                   beyond.range_m + sign[1] * room_m * 0.99, beyond.range_gain),
                            warm=True, atol_m=5e-4)
        net.refraction = Refraction(state_n0, net.refraction.scale_height_m)
        net.refraction = Refraction(n0, net.refraction.scale_height_m + 100.0)   # another profile: anew
        check(large, warm=False, atol_m=1e-6)
        # Another height model: the kept plots (their heights) are read again, and placed anew.
        heights.register_sql(con, dataclasses.replace(height_model_of(settings), qnh_hpa=1003.0))
        align_plots.forget(con)
        kept = align_plots.kept_plots(con, params, settings, g_radar, n_plots)
        check(large, warm=False, atol_m=1e-6)
        # The sums of a pass placed from the state against one placed anew: centroids within 0.5 mm.
        warm_sums = align_plots.group_sums(con, params, settings, net, small, g_radar, n_plots)
        align_plots.forget(con)
        full_sums = align_plots.group_sums(con, params, settings, net, small, g_radar, n_plots)
    n = full_sums[9]
    np.testing.assert_array_equal(warm_sums[9], n)
    np.testing.assert_allclose(warm_sums[:3] / n, full_sums[:3] / n, rtol=0, atol=5e-4)


def test_plots_kept_without_room_for_the_state_are_placed_anew_each_pass(store_db):
    with _grouped(store_db) as (con, net, settings, cols, g_radar):
        n_plots = int(cols["n_plots"].sum())
        mb = -(-n_plots * align_plots._BYTES_PER_PLOT // 2 ** 20)             # the plots fit, the state not
        assert n_plots * (align_plots._BYTES_PER_PLOT + placement_cache.STATE_BYTES_PER_PLOT) > mb * 2 ** 20
        tight = dataclasses.replace(settings, plot_cache_mb=mb)
        params = align.window_params(tight)
        b = Biases(np.full(len(net), 0.1), np.full(len(net), 30.0), np.zeros(len(net)))
        sums = [align_plots.group_sums(con, params, tight, net, b, g_radar, n_plots) for _ in range(2)]
        kept = align_plots.kept_plots(con, params, tight, g_radar, n_plots)
        assert kept is not None and not kept.stateful and kept.state is None
        assert kept.plan(net, b) == [None] * len(net)
        align_plots.forget(con)
        roomy = align_plots.group_sums(con, params, settings, net, b, g_radar, n_plots)
    for s in sums:
        np.testing.assert_array_equal(s[9], roomy[9])
        np.testing.assert_allclose(s[:3] / s[9], roomy[:3] / roomy[9], rtol=0, atol=1e-9)


def _rows_sorted(parts):
    cols = [np.concatenate([p[i] for p in parts]) for i in range(5)]
    order = np.lexsort((cols[4], cols[1], cols[0]))
    return [c[order] for c in cols]


def test_plots_of_a_slice_with_every_height_read_as_stored(store_db, tmp_path):
    """No plot lacks altitude_m: the plots are read without the height model (plots_geometric.sql),
    the same rows and values as plots.sql; a slice with pressure-only plots is read through it."""
    with _grouped(store_db) as (con, net, settings, cols, g_radar):
        params = align.window_params(settings)
        assert align_plots._plots_sql(con, params) == sqlfiles.load("estimate/align/plots_geometric")
        fast = _rows_sorted(align_plots._read_all(con, params))
        full = con.sql(sqlfiles.load("estimate/align/plots"), params=params).to_arrow_table()
        ref = _rows_sorted([tuple(full.column(i).to_numpy() for i in range(5))])
    assert len(fast[0]) == int(cols["n_plots"].sum()) > 2e4
    for f, r in zip(fast, ref):
        np.testing.assert_array_equal(f, r)
    db = tmp_path / "pressure.duckdb"
    shutil.copy(store_db, db)
    with store.connect(db) as con:
        con.execute("UPDATE plots SET pressure_altitude_ft = altitude_m / 0.3048, altitude_m = NULL "
                    "WHERE rowid % 7 = 0")
    with _grouped(db) as (con, net, settings, cols, g_radar):
        params = align.window_params(settings)
        assert align_plots._plots_sql(con, params) == sqlfiles.load("estimate/align/plots")
        heights_m = np.concatenate([p[3] for p in align_plots._read_all(con, params)])
    assert np.isfinite(heights_m).all() and len(heights_m) > 2e4
