"""The robust fit's warm start and stopping rule against a fit run to a tight convergence.

On a seeded simulation of pipeline.sim (8 radars, 0.5 h), the run's
``solve_increment`` calls are kept and replayed three ways: the reference
(cold starts, the fixed rule pushed to a step of 1e-9 tolerances and Huber
weights still by 1e-12), main's default before the warm start (cold starts,
the fixed rule: step below 0.05 tolerances, weights by 1e-2, an exact
evaluation and Jacobian at every solution, weights a round late, a full build
of the normal equations each round) and the default (warm starts, the bounds
rule, each round's own weights, kept normal matrices).  Each replayed increment takes its own variant's previous one.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import simulated_store

from pipeline import calibration
from pipeline.estimate import solve, solve_part, solve_robust
from pipeline.settings import RunSettings
from pipeline.store.db import connect

REFERENCE = {"STOPPING": "fixed", "CONVERGED_STEP": 1e-9, "CONVERGED_WEIGHTS": 1e-12, "MAX_ROUNDS": 400,
             "WARM_START": False, "EXACT_MOVE": -1.0, "CURRENT_WEIGHTS": False,
             "FROZEN_INFORMATION": 0.0, "PROVISIONAL_MOVE": 0.0}
COLD = {"STOPPING": "fixed", "WARM_START": False, "EXACT_MOVE": -1.0, "CURRENT_WEIGHTS": False,
             "FROZEN_INFORMATION": 0.0, "PROVISIONAL_MOVE": 0.0}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(store, the pickled (args, kwargs) of each solve_increment call of a default calibration, its output)."""
    db = simulated_store(tmp_path_factory.mktemp("warm"), {"seed": 5, "n_radars": 8, "hours": 0.5})
    kept, real = [], solve.solve_increment

    def keep(*args, **kwargs):
        kept.append(pickle.dumps((args, {n: v for n, v in kwargs.items() if n != "previous"})))
        return real(*args, **kwargs)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(solve, "solve_increment", keep)
        out = _calibrated(db)
    assert len(kept) >= 2
    return db, kept, out


def _calibrated(db):
    settings = RunSettings()
    con = connect(db, read_only=True)
    try:
        return calibration.calibrate(con, calibration.measured_network(con, settings), settings)
    finally:
        con.close()


def _replay(calls, variant: dict) -> list:
    with pytest.MonkeyPatch.context() as m:
        for name, value in variant.items():
            m.setattr(solve_robust, name, value)
        out = []
        for blob in calls:
            args, kwargs = pickle.loads(blob)
            out.append(solve.solve_increment(*args, **kwargs, previous=out[-1] if out else None))
    return out


def _distance(a, b) -> tuple[float, float, float]:
    """(azimuth deg, range m, covariance relative to its diagonal's scale) between two increments."""
    d_az = float(np.max(np.abs(a.delta.azimuth_deg - b.delta.azimuth_deg)))
    d_r = float(np.max(np.abs(a.delta.range_m - b.delta.range_m)))
    scale = np.sqrt(np.outer(np.diag(b.cov), np.diag(b.cov)))
    ok = np.isfinite(b.cov) & (scale > 0)
    return d_az, d_r, float(np.max(np.abs(a.cov - b.cov)[ok] / scale[ok]))


def _evaluations(calls, variant: dict) -> tuple[list, int]:
    """(increments, exact model evaluations and Jacobians of the parts) of a replay."""
    counted = []
    with pytest.MonkeyPatch.context() as m:
        for method in ("e", "derivatives"):
            real = getattr(solve_part.PartModel, method)
            m.setattr(solve_part.PartModel, method,
                      lambda self, *a, _real=real, **k: counted.append(1) or _real(self, *a, **k))
        out = _replay(calls, variant)
    return out, len(counted)


def test_warm_fit_lands_on_the_tightly_converged_fit(run):
    calls = run[1]
    ref = _replay(calls, REFERENCE)
    cold, n_cold = _evaluations(calls, COLD)
    warm, n_warm = _evaluations(calls, {})
    s = RunSettings()
    tol = np.array([s.tol_azimuth_deg, s.tol_range_m])
    for i, (r, c, w) in enumerate(zip(ref, cold, warm)):
        assert np.array_equal(r.estimable, w.estimable) and r.estimable.sum() >= 6
        d_warm, d_cold = _distance(w, r), _distance(c, r)
        move = max(np.max(np.abs(r.delta.azimuth_deg)) / tol[0], np.max(np.abs(r.delta.range_m)) / tol[1])
        print(f"increment {i + 1} (moves {move:.3g} tolerances): rounds ref {r.rounds} cold {c.rounds} "
              f"warm {w.rounds}; warm {d_warm[0]:.1e} deg {d_warm[1]:.1e} m cov {d_warm[2]:.1e}; "
              f"cold {d_cold[0]:.1e} deg {d_cold[1]:.1e} m cov {d_cold[2]:.1e}")
        if move > solve_robust.PROVISIONAL_MOVE:
            # Provisional (the run aligns again and re-linearises after it): within its stopping
            # bound, a tenth of a tolerance or PROVISIONAL_STOP of its move; its covariance only
            # judges separability.
            bound = max(solve_robust.STOP_STEP, solve_robust.PROVISIONAL_STOP * move)
            assert d_warm[0] < bound * tol[0] and d_warm[1] < bound * tol[1] and d_warm[2] < 0.05
            continue
        assert d_warm[0] < 1e-7 and d_warm[1] < 1e-4 and d_warm[2] < 2e-4
        for dw, dc in zip(d_warm, d_cold):
            assert dw <= 10.0 * dc
    assert move <= solve_robust.PROVISIONAL_MOVE       # the last increment was held to the strict bounds
    # Solutions within EXACT_MOVE tolerances of an exact evaluation (or provisional) are not evaluated again.
    print(f"exact evaluations and Jacobians: cold {n_cold}, warm {n_warm}")
    assert n_warm < 0.75 * n_cold


def test_provisional_increments_end_where_converged_ones_do(run, monkeypatch):
    """The whole calibration (each iteration aligned with the biases so far) with every increment
    converged on the exact model: the same iterations and the same final estimates."""
    db, _, out = run
    monkeypatch.setattr(solve_robust, "PROVISIONAL_MOVE", 0.0)
    full = _calibrated(db)
    assert len(out.iterations) == len(full.iterations) and out.converged and full.converged
    d_az = np.max(np.abs(out.biases.azimuth_deg - full.biases.azimuth_deg))
    print(f"provisional against converged: azimuth {d_az:.1e} deg, range "
          f"{np.max(np.abs(out.biases.range_m - full.biases.range_m)):.1e} m, covariance "
          f"{_distance(out.increment, full.increment)[2]:.1e}")
    assert np.max(np.abs(out.biases.azimuth_deg - full.biases.azimuth_deg)) < 1e-7
    assert np.max(np.abs(out.biases.range_m - full.biases.range_m)) < 1e-4
    assert _distance(out.increment, full.increment)[2] < 2e-4
    clocks = np.isfinite(full.timing.offset_s)
    assert clocks.sum() >= 6 and np.max(np.abs(out.timing.offset_s[clocks] - full.timing.offset_s[clocks])) < 1e-6
