"""The fast robust solve (analytic Jacobian, linear steps) against the path it replaced, on a seeded
simulation of pipeline.sim (8 radars, 0.5 h): the same estimates to the convergence tolerance.

The reference is the previous release's path run in the test: forward-difference
Jacobian (``solve_base.JACOBIAN = "differences"``) and every step evaluated exactly
(``solve_robust.LINEAR_STEPS = False``).
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import calibration
from pipeline import sim
from pipeline.estimate import solve_base, solve_part, solve_robust
from pipeline.settings import RunSettings
from pipeline.store import ingest
from pipeline.store.db import connect


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fast")
    sim.simulate(folder, seed=5, n_radars=8, hours=0.5)
    db = folder / "s.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    return db


def _calibrated(db, monkeypatch, reference: bool):
    """(calibration output, exact model evaluations) with the reference path or the default one."""
    with monkeypatch.context() as m:
        if reference:
            m.setattr(solve_base, "JACOBIAN", "differences")
            m.setattr(solve_robust, "LINEAR_STEPS", False)
        calls = []
        real = solve_part.PartModel.e
        m.setattr(solve_part.PartModel, "e", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
        settings = RunSettings()
        con = connect(db, read_only=True)
        try:
            out = calibration.calibrate(con, calibration.measured_network(con, settings), settings)
        finally:
            con.close()
    return out, len(calls)


@pytest.fixture(scope="module")
def default_run(store):
    """(output, exact model evaluations, what each problem took over) of the default path, once."""
    taken = []
    real = solve_base.Problem.take_over

    def counted(self, made):
        before = set(self._made)
        real(self, made)
        taken.append(set(self._made) - before)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(solve_base.Problem, "take_over", counted)
        out, n_evaluations = _calibrated(store, m, reference=False)
    return out, n_evaluations, taken


def test_fast_solve_estimates_what_the_previous_path_does(store, default_run, monkeypatch):
    ref, n_ref = _calibrated(store, monkeypatch, reference=True)
    new, n_new, _ = default_run
    est = ref.increment.estimable
    assert est.sum() >= 6 and np.array_equal(est, new.increment.estimable)
    assert np.max(np.abs(new.biases.azimuth_deg - ref.biases.azimuth_deg)) < 1e-6
    assert np.max(np.abs(new.biases.range_m - ref.biases.range_m)) < 1e-3
    k = ref.increment.k
    sig_ref = np.sqrt(np.diag(ref.increment.cov)).reshape(-1, k)[est]
    sig_new = np.sqrt(np.diag(new.increment.cov)).reshape(-1, k)[est]
    np.testing.assert_allclose(sig_new, sig_ref, rtol=0.01)
    np.testing.assert_allclose(new.increment.global_delta, ref.increment.global_delta, rtol=0, atol=0.05)
    clocks = np.isfinite(ref.timing.offset_s)
    assert clocks.sum() >= 6 and np.array_equal(clocks, np.isfinite(new.timing.offset_s))
    assert np.max(np.abs(new.timing.offset_s[clocks] - ref.timing.offset_s[clocks])) < 1e-4
    # Fewer exact evaluations: the Jacobian is not differences, small steps are predictions.
    assert n_new < 0.5 * n_ref


def test_solve_in_halves_on_threads_equals_the_solve_in_one_piece(store, default_run, monkeypatch):
    """The normal equations in two halves of the fragments on threads (and the model's parts on the
    same halves) against one piece (the default below 20k groups): the same calibration to rounding."""
    from pipeline.estimate import solve_normal
    one = default_run[0]
    assert one.alignment.n_groups < min(solve_normal.PARALLEL_GROUPS, solve_base.MODEL_PARALLEL_GROUPS)
    monkeypatch.setattr(solve_normal, "PARALLEL_GROUPS", 500)
    monkeypatch.setattr(solve_base, "MODEL_PARALLEL_GROUPS", 500)
    two = _calibrated(store, monkeypatch, reference=False)[0]
    assert one.alignment.n_groups > 2 * 500
    assert np.array_equal(one.increment.estimable, two.increment.estimable) and one.increment.estimable.sum() >= 6
    assert len(one.iterations) == len(two.iterations)
    assert np.max(np.abs(two.biases.azimuth_deg - one.biases.azimuth_deg)) < 1e-10
    assert np.max(np.abs(two.biases.range_m - one.biases.range_m)) < 1e-7
    c1, c2 = one.increment.cov, two.increment.cov
    scale = np.sqrt(np.outer(np.diag(c1), np.diag(c1)))
    ok = np.isfinite(c1)
    assert ok.sum() >= 36 and np.array_equal(ok, np.isfinite(c2))
    assert np.max(np.abs(c2 - c1)[ok] / scale[ok]) < 1e-9


def test_increment_on_the_same_groups_takes_over_what_they_made(store, default_run, monkeypatch):
    """An increment on the previous one's groups takes over their fragments, aircraft and layout
    (not made again): the calibration is the same, bit for bit, as with everything made anew."""
    reused, _, taken = default_run
    monkeypatch.setattr(solve_base, "GROUP_MADE", ())
    fresh = _calibrated(store, monkeypatch, reference=False)[0]
    assert {"fragments", "aircraft", "layout", "fragment_keys"} in [t - {"groups_key"} for t in taken]
    np.testing.assert_array_equal(reused.biases.azimuth_deg, fresh.biases.azimuth_deg)
    np.testing.assert_array_equal(reused.biases.range_m, fresh.biases.range_m)
    np.testing.assert_array_equal(reused.increment.cov, fresh.increment.cov)
    np.testing.assert_array_equal(reused.increment.fragment_range_offset_m, fresh.increment.fragment_range_offset_m)
    # What is taken over (a threads' pool among it) stays in the process: not pickled with the result.
    import pickle
    assert reused.increment.groups_made is not None
    back = pickle.loads(pickle.dumps(reused.increment))
    assert back.groups_made is None
    np.testing.assert_array_equal(back.cov, reused.increment.cov)
