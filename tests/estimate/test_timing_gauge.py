"""The clock-offset gauge: a time reference with no pairs falls back to mean zero, and says so."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.estimate.timing import _per_radar

TRUE_S = np.array([0.3, -0.1, -0.2])          # radars 0-2; radar 3 has no pair at all


def _pairs():
    """Exact pair offsets (a relative to b) among radars 0-2, one fragment each."""
    out = []
    for k, (a, b) in enumerate([(0, 1), (1, 2), (0, 2)]):
        d = TRUE_S[a] - TRUE_S[b]
        out.append((a, b, d, 0.01, 50, 1, (np.array([k]), np.array([d]), np.array([1.0]))))
    return out


def test_a_reference_with_pairs_pins_that_radar_at_zero():
    offset, _, _, est, _, notes, absolute = _per_radar(_pairs(), 4, np.ones(4, bool), 0)
    assert not absolute
    assert notes == []
    assert offset[:3] == pytest.approx(TRUE_S - TRUE_S[0], abs=1e-12)
    assert list(est) == [True, True, True, False]


def test_a_reference_without_pairs_falls_back_to_mean_zero():
    offset, _, _, est, reason, notes, _ = _per_radar(_pairs(), 4, np.ones(4, bool), 3)
    assert len(notes) == 1 and "mean-zero gauge" in notes[0]
    assert offset[:3] == pytest.approx(TRUE_S - TRUE_S.mean(), abs=1e-12)
    assert np.isnan(offset[3]) and not est[3]
    assert reason[3] == "no radar pair with enough matched plots"
