"""Clock anchors: an absolute observation of one radar's offset removes the gauge."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.estimate.anchors import ClockAnchor
from pipeline.estimate.timing import _per_radar

TRUE_S = np.array([0.3, -0.1, -0.2, 0.45])     # absolute offsets: radar time stamp minus GNSS time


def _pairs(noise_s=0.0, seed=0):
    """Pair offsets (a relative to b) among radars 0-3, a few fragments each."""
    rng = np.random.default_rng(seed)
    out = []
    for k, (a, b) in enumerate([(0, 1), (1, 2), (0, 2), (2, 3), (1, 3)]):
        o = TRUE_S[a] - TRUE_S[b] + rng.normal(0, noise_s, 5)
        out.append((a, b, o.mean(), 0.01, 250, 5, (np.arange(5) + 10 * k, o, np.full(5, 1e4))))
    return out


def test_one_anchor_makes_offsets_absolute_with_known_values():
    anchor = ClockAnchor(radar=2, offset_s=float(TRUE_S[2]), sigma_s=0.002)
    offset, sigma, _, est, _, notes, absolute = _per_radar(_pairs(), 4, np.ones(4, bool), None, [anchor])
    assert absolute and notes == []
    assert offset == pytest.approx(TRUE_S, abs=1e-9)
    # The anchored radar's sigma is at least its anchor's; the others add the pairs' error.
    assert sigma[2] == pytest.approx(0.002, rel=0.05)
    assert np.all(sigma[[0, 1, 3]] > sigma[2])


def test_without_anchor_the_gauge_is_mean_zero():
    offset, _, _, _, _, _, absolute = _per_radar(_pairs(), 4, np.ones(4, bool), None, [])
    assert not absolute
    assert offset == pytest.approx(TRUE_S - TRUE_S.mean(), abs=1e-9)


def test_two_anchors_are_weighted_and_a_reference_is_then_not_used():
    # Two anchors disagreeing with the network by +-10 ms with equal sigma: the
    # common shift is fixed by both (their errors cancel), each is pulled towards the network.
    anchors = [ClockAnchor(0, float(TRUE_S[0]) + 0.01, 0.005), ClockAnchor(3, float(TRUE_S[3]) - 0.01, 0.005)]
    offset, _, _, _, _, notes, absolute = _per_radar(_pairs(), 4, np.ones(4, bool), 1, anchors)
    assert absolute and len(notes) == 1 and "time reference is not used" in notes[0]
    err = offset - TRUE_S
    assert err[0] + err[3] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < err[0] < 0.01 and -0.01 < err[3] < 0.0


def test_an_anchor_on_a_radar_without_pairs_leaves_the_gauge():
    offset, _, _, est, _, _, absolute = _per_radar(_pairs()[:3], 4, np.ones(4, bool), None,
                                                   [ClockAnchor(3, 0.45, 0.002)])
    assert not absolute and not est[3]
    assert offset[:3] == pytest.approx(TRUE_S[:3] - TRUE_S[:3].mean(), abs=1e-9)
