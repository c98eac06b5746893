"""Exact normal-equation builds on a kept build's Jacobian (solve_frozen.updated_build, solve_robust's
_exact_build) against whole builds: on random equations and on a seeded simulation's calibration."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from pipeline import calibration
from pipeline.estimate import solve, solve_frozen, solve_normal, solve_robust
from pipeline.estimate.solve_normal import Aircraft, Layout
from pipeline.settings import RunSettings
from pipeline.store.db import connect

from test_solve_fast import store  # noqa: F401  (the seeded simulation of 8 radars, 0.5 h)
from test_solve_normal import _random_problem


def _equations(seed):
    """A random problem ordered in halves, its layout's arguments and a second point (a step later)."""
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=seed, n_frag=300, R=7, k=2, n_g=1,
                                                                    n_air=40)
    order = solve_normal.order_in_halves(fid, n_frag, ridx)
    fid, ridx, J, Jg, ja, e, w = (x[order] for x in (fid, ridx, J, Jg, ja, e, w))
    air = Aircraft(air.index[order], air.n, air.inv_prior)
    rng = np.random.default_rng(seed + 100)
    A = rng.normal(size=(P, P))
    anchor, delta = (A @ A.T * 1e-3, rng.normal(size=P) * 0.1), rng.normal(size=P) * 0.1
    point = (e + rng.normal(size=len(e)), rng.normal(size=air.n), anchor, 2 * delta)
    return (fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air), (rng.normal(size=air.n), anchor, delta), point


@pytest.mark.parametrize("in_halves", [True, False])
def test_updated_build_is_the_whole_build_at_the_new_weights(monkeypatch, in_halves):
    """Weights changed on a few groups (one of them left out of the kept build, with a row of the
    Jacobian that was not finite then): the whole build's equations, to rounding."""
    (fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air), (a_cur, anchor, delta), (e2, a2, anchor2, delta2) = \
        _equations(21)
    monkeypatch.setattr(solve_normal, "PARALLEL_GROUPS", 100)
    rng = np.random.default_rng(8)
    changed = rng.choice(len(w), 12, replace=False)
    w_new = w.copy()
    w_new[changed] *= rng.uniform(0.2, 0.9, len(changed))
    w_kept, J_kept = w.copy(), J.copy()
    w_kept[changed[0]], J_kept[changed[0]] = 0.0, 1e30     # left out of the kept build
    with ThreadPoolExecutor(2) as pool:
        layout = Layout(fid, ridx, n_frag, k, P - 1, P, air, pool=pool if in_halves else None)
        assert (layout.halves is not None) == in_halves
        kept = layout.normal_equations(J_kept, Jg, ja, e, w_kept, a_cur, anchor, delta)
        whole = layout.normal_equations(J, Jg, ja, e2, w_new, a2, anchor2, delta2)
        updated = solve_frozen.updated_build(layout, kept, w_kept, J, Jg, ja, e2, w_new, a2, anchor2, delta2)
        # Weights changed everywhere: built whole (None).
        assert solve_frozen.updated_build(layout, kept, w_kept, J, Jg, ja, e2, w_new * 1.1, a2, anchor2,
                                          delta2) is None
    for name in ("N", "grad", "e_t", "W_f", "N_ta", "N_aa", "g_a"):
        a, b = getattr(whole, name), getattr(updated, name)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.max(np.abs(a)), err_msg=name)
    for a, b in zip(whole.sums, updated.sums):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.max(np.abs(a)))
    # (The weights moved the matrix: the kept one is not the answer.)
    assert np.max(np.abs(whole.N - kept.N)) > 1e-3 * np.max(np.abs(whole.N))


def _calibrated(db, monkeypatch, counted: dict):
    """The calibration's output, counting the fit's builds (whole, kept matrix, updated) and rounds."""
    settings = RunSettings()
    for module, name in ((solve_normal.Layout, "normal_equations"), (solve_robust, "gradient_round"),
                         (solve_robust, "updated_build")):
        real = getattr(module, name)
        def counting(*a, _real=real, _name=name, **kw):
            out = _real(*a, **kw)
            counted[_name] = counted.get(_name, 0) + (out is not None)
            return out
        monkeypatch.setattr(module, name, counting)
    real_fit = solve_robust.RobustGLS.fit

    def fit(self, problem):
        out = real_fit(self, problem)
        counted.setdefault("rounds", []).append(out.rounds)
        return out
    monkeypatch.setattr(solve_robust.RobustGLS, "fit", fit)
    con = connect(db, read_only=True)
    try:
        return calibration.calibrate(con, calibration.measured_network(con, settings), settings)
    finally:
        con.close()


def _largest_differences(a, b):
    c1, c2 = a.increment.cov, b.increment.cov
    scale = np.sqrt(np.outer(np.diag(c1), np.diag(c1)))
    ok = np.isfinite(c1)
    assert ok.sum() >= 36 and np.array_equal(ok, np.isfinite(c2))
    return (np.max(np.abs(a.biases.azimuth_deg - b.biases.azimuth_deg)),
            np.max(np.abs(a.biases.range_m - b.biases.range_m)), np.max(np.abs(c2 - c1)[ok] / scale[ok]))


def test_fit_on_updated_builds_is_the_fit_on_whole_builds(store, monkeypatch):
    """The calibration with updated builds (and the judged globals' equations as the cold fit's first
    round) against every exact build made whole: the same iterations, biases and covariances to
    rounding, with fewer whole builds."""
    counted_new, counted_old = {}, {}
    with monkeypatch.context() as m:
        new = _calibrated(store, m, counted_new)
    with monkeypatch.context() as m:
        m.setattr(solve_robust, "UPDATED_BUILDS", False)
        real = solve._judge_globals

        def judged_without_equations(*a, **kw):
            out = real(*a, **kw)
            if out[2] is not None:
                out[2].origin_normal = None
            return out
        m.setattr(solve, "_judge_globals", judged_without_equations)
        old = _calibrated(store, m, counted_old)
    assert np.array_equal(new.increment.estimable, old.increment.estimable) and new.increment.estimable.sum() >= 6
    assert len(new.iterations) == len(old.iterations)
    assert counted_new["rounds"] == counted_old["rounds"] and len(counted_new["rounds"]) >= 3
    d_az, d_r, d_cov = _largest_differences(new, old)
    print(f"updated vs whole builds: {d_az:.1e} deg, {d_r:.1e} m, covariance {d_cov:.1e} relative")
    assert d_az < 1e-11 and d_r < 1e-8 and d_cov < 1e-9
    assert counted_old.get("updated_build", 0) == 0
    assert counted_new.get("updated_build", 0) + counted_new.get("gradient_round", 0) > \
        counted_old.get("gradient_round", 0)
    assert counted_new["normal_equations"] < counted_old["normal_equations"]
