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
             "FROZEN_INFORMATION": 0.0}
COLD = {"STOPPING": "fixed", "WARM_START": False, "EXACT_MOVE": -1.0, "CURRENT_WEIGHTS": False,
             "FROZEN_INFORMATION": 0.0}


@pytest.fixture(scope="module")
def calls(tmp_path_factory):
    """The pickled (args, kwargs) of each solve_increment call of a default calibration."""
    db = simulated_store(tmp_path_factory.mktemp("warm"), {"seed": 5, "n_radars": 8, "hours": 0.5})
    kept, real = [], solve.solve_increment

    def keep(*args, **kwargs):
        kept.append(pickle.dumps((args, {n: v for n, v in kwargs.items() if n != "previous"})))
        return real(*args, **kwargs)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(solve, "solve_increment", keep)
        settings = RunSettings()
        con = connect(db, read_only=True)
        try:
            calibration.calibrate(con, calibration.measured_network(con, settings), settings)
        finally:
            con.close()
    assert len(kept) >= 2
    return kept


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


def test_warm_fit_lands_on_the_tightly_converged_fit(calls):
    ref = _replay(calls, REFERENCE)
    cold, n_cold = _evaluations(calls, COLD)
    warm, n_warm = _evaluations(calls, {})
    s = RunSettings()
    for i, (r, c, w) in enumerate(zip(ref, cold, warm)):
        assert np.array_equal(r.estimable, w.estimable) and r.estimable.sum() >= 6
        d_warm, d_cold = _distance(w, r), _distance(c, r)
        print(f"increment {i + 1}: rounds ref {r.rounds} cold {c.rounds} warm {w.rounds}; "
              f"warm {d_warm[0]:.1e} deg {d_warm[1]:.1e} m cov {d_warm[2]:.1e}; "
              f"cold {d_cold[0]:.1e} deg {d_cold[1]:.1e} m cov {d_cold[2]:.1e}")
        # The first increment starts cold, as main's: held to the rule's own bounds (main's is
        # no closer); the later ones, started warm, to 1e-7 deg and 1e-4 m.
        az, rng = (1e-7, 1e-4) if i else (solve_robust.STOP_STEP * s.tol_azimuth_deg,
                                          solve_robust.STOP_STEP * s.tol_range_m)
        assert d_warm[0] < az and d_warm[1] < rng and d_warm[2] < 2e-4
        for dw, dc in zip(d_warm, d_cold):
            assert dw <= 10.0 * dc
    # Solutions within EXACT_MOVE tolerances of an exact evaluation are not evaluated again.
    print(f"exact evaluations and Jacobians: cold {n_cold}, warm {n_warm}")
    assert n_warm < n_cold
