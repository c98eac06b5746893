"""Noise model: the chi-square quantiles of the straightness gate and the trimming."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline.estimate import noise


@pytest.mark.parametrize("q", [0.5, 0.9, 0.99, 0.999, 0.9999])
def test_chi2_ratio_is_scipy_stats_quantile_bit_for_bit(q):
    dof = np.r_[np.arange(1, 2001), [5000, 10_000, 100_000]]
    got = noise.chi2_ratio(q, dof)
    assert np.array_equal(got, chi2.ppf(q, dof) / dof)
    # Known values: chi2(0.999, 1) = 10.828, chi2(0.99, 10) = 23.209 (tables).
    if q == 0.999:
        assert abs(got[0] - 10.8276) < 1e-4
    if q == 0.99:
        assert abs(got[9] * 10 - 23.2093) < 1e-4


def test_chi2_ratio_keeps_shape_and_order():
    dof = np.array([[30, 6], [6, 198]])
    got = noise.chi2_ratio(0.999, dof)
    assert got.shape == (2, 2)
    assert got[0, 1] == got[1, 0] == chi2.ppf(0.999, 6) / 6
    assert got[0, 0] == chi2.ppf(0.999, 30) / 30 and got[1, 1] == chi2.ppf(0.999, 198) / 198
