"""benchmarks/crb.py's bound at the truth of a small realistic world, against the run's own model covariance."""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np
import pytest

CRB_PY = Path(__file__).resolve().parents[2] / "benchmarks" / "crb.py"


@pytest.fixture(scope="module")
def crb():
    spec = importlib.util.spec_from_file_location("bench_crb", CRB_PY)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bound_at_the_truth_matches_the_runs_model_covariance(crb, tmp_path):
    """6 radars, 0.15 h, 100 aircraft: the run's not-clustered covariance (estimated noise, at its estimate) is the
    bound built at the truth (true noise) within the noise estimates' and the point's difference."""
    args = argparse.Namespace(hours=0.15, radars=6, aircraft=100)
    truth, db, settings, out = crb.run_world(tmp_path / "w", 3, args, realistic=True)
    b = crb.bounds(db, settings, truth, out)
    inc, k = out.increment, out.increment.k
    est = np.flatnonzero(inc.estimable)
    assert len(est) >= 5
    for j in range(2):                               # azimuth, range
        idx = est * k + j
        plot = np.sqrt(np.diag(b["plot"])[idx])
        solve = np.sqrt(np.diag(b["solve"])[idx])
        model = np.sqrt(np.diag(inc.cov_model)[idx])
        assert np.isfinite(plot).all()
        # The centroid reduction keeps the plots' information (measured 1.00-1.01 on 12-radar hours).
        assert np.all(np.abs(solve / plot - 1.0) < 0.02), solve / plot
        # Measured 0.98-1.02: the noise estimates are within a few per cent of the truth.
        assert np.all(np.abs(model / plot - 1.0) < 0.1), model / plot
