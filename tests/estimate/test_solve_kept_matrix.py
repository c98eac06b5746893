"""The robust fit's kept normal matrices (solve_robust._exact_build: the solution's on the rounds' last
build with its weights; the cold fit's first round on the judged globals' equations) against every
exact build made whole, on a seeded simulation's calibration."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import calibration
from pipeline.estimate import solve, solve_normal, solve_robust
from pipeline.settings import RunSettings
from pipeline.store.db import connect

from test_solve_fast import store  # noqa: F401  (the seeded simulation of 8 radars, 0.5 h)


def _calibrated(db, monkeypatch, counted: dict):
    """The calibration's output, counting the fit's builds (whole, on a kept matrix) and rounds."""
    settings = RunSettings()
    for module, name in ((solve_normal.Layout, "normal_equations"), (solve_robust, "gradient_round")):
        real = getattr(module, name)
        def counting(*a, _real=real, _name=name, **kw):
            out = _real(*a, **kw)
            counted[_name] = counted.get(_name, 0) + 1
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


def _reference(store, monkeypatch, counted):
    """The calibration with every exact build made whole (the releases before)."""
    monkeypatch.setattr(solve_robust, "KEEP_BUILT_MATRIX", False)
    real = solve._judge_globals

    def judged_without_equations(*a, **kw):
        out = real(*a, **kw)
        if out[2] is not None:
            out[2].origin_normal = None
        return out
    monkeypatch.setattr(solve, "_judge_globals", judged_without_equations)
    return _calibrated(store, monkeypatch, counted)


def _assert_same(new, old, counted_new, counted_old):
    """The same rounds and biases, bit for bit (the rounds' builds are the same), the covariances to
    rounding (the solution's residual sums made by gradient_round's sums)."""
    assert np.array_equal(new.increment.estimable, old.increment.estimable) and new.increment.estimable.sum() >= 6
    assert len(new.iterations) == len(old.iterations)
    assert counted_new["rounds"] == counted_old["rounds"] and len(counted_new["rounds"]) >= 3
    np.testing.assert_array_equal(new.biases.azimuth_deg, old.biases.azimuth_deg)
    np.testing.assert_array_equal(new.biases.range_m, old.biases.range_m)
    c1, c2 = old.increment.cov, new.increment.cov
    scale = np.sqrt(np.outer(np.diag(c1), np.diag(c1)))
    ok = np.isfinite(c1)
    assert ok.sum() >= 36 and np.array_equal(ok, np.isfinite(c2))
    assert np.max(np.abs(c2 - c1)[ok] / scale[ok]) < 1e-12


def test_cold_fit_takes_the_judged_globals_equations(store, monkeypatch):
    """The default calibration against every build made whole: one whole build fewer (the cold fit's
    first round), the same results."""
    counted_new, counted_old = {}, {}
    with monkeypatch.context() as m:
        new = _calibrated(store, m, counted_new)
    with monkeypatch.context() as m:
        old = _reference(store, m, counted_old)
    _assert_same(new, old, counted_new, counted_old)
    assert counted_new["normal_equations"] == counted_old["normal_equations"] - 1


def test_solution_keeps_the_last_builds_matrix_at_its_weights(store, monkeypatch):
    """Every round built whole (no frozen rounds): the solution's equations are the last round's
    matrix, with the same weights, and only its residual sums are made again (gradient_round)."""
    counted_new, counted_old = {}, {}
    with monkeypatch.context() as m:
        m.setattr(solve_robust, "FROZEN_INFORMATION", 0.0)
        new = _calibrated(store, m, counted_new)
    with monkeypatch.context() as m:
        m.setattr(solve_robust, "FROZEN_INFORMATION", 0.0)
        old = _reference(store, m, counted_old)
    _assert_same(new, old, counted_new, counted_old)
    assert counted_old.get("gradient_round", 0) == 0
    kept = counted_new.get("gradient_round", 0)
    assert kept >= 2 and counted_new["normal_equations"] == counted_old["normal_equations"] - 1 - kept
