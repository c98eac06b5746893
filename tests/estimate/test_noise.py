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


class _Settings:
    nominal_range_noise_m = 60.0
    nominal_azimuth_noise_deg = 0.1


def _groups(range_noise_m, azimuth_noise_deg, n=600, slant_km=(40.0, 250.0), seed=0, dof=20):
    """Synthetic per-group scatters of one radar with known noise, at elevation, chi-square distributed."""
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(ang), np.sin(ang)], -1)
    rad = rng.uniform(0, 2 * np.pi, n)
    radial = np.stack([np.sin(rad), np.cos(rad)], -1)
    slant = rng.uniform(*slant_km, n) * 1e3
    height = rng.uniform(3000.0, 12000.0, n)
    site_h = np.array([120.0])
    true = noise.NoiseModel(np.array([range_noise_m]), np.array([azimuth_noise_deg]), np.zeros(1), site_h)
    var = true.variance_along(np.zeros(n, int), normal, radial, slant, height)
    scatter = var * rng.chisquare(dof, n) / dof
    return dict(radar=np.zeros(n, int), scatter_var=scatter, normal=normal, radial=radial, slant_m=slant,
                n_radars=1, settings=_Settings(), dof=np.full(n, dof), height_m=height, site_h_m=site_h)


def test_known_noise_40_m_and_0_05_deg_is_recovered_not_clamped():
    fitted = noise.fit(**_groups(40.0, 0.05))
    # Trimming at the 0.99 quantile takes about 1% off the variance (0.5% off sigma).
    assert fitted.range_noise_m[0] == pytest.approx(40.0, rel=0.04)
    assert fitted.azimuth_noise_deg[0] == pytest.approx(0.05, rel=0.03)
    small = noise.fit(**_groups(8.0, 0.02, seed=1))       # below the old 15 m / 0.01 deg floors
    assert small.range_noise_m[0] == pytest.approx(8.0, rel=0.06)


def test_range_noise_hidden_by_azimuth_noise_gets_a_finite_sensible_value():
    # 0.3 deg at 150-250 km is 800-1300 m across: 20 m of range noise is invisible.
    fitted = noise.fit(**_groups(20.0, 0.3, slant_km=(150.0, 250.0), seed=2))
    assert fitted.azimuth_noise_deg[0] == pytest.approx(0.3, rel=0.03)
    assert 5.0 < fitted.range_noise_m[0] < 2.0 * _Settings.nominal_range_noise_m


def test_ground_projection_at_elevation_against_hand_computed_values():
    # Slant 5 km to a target 3 km above the radar: ground ~4 km (flat: 3-4-5), dg/dr = r/g = 1.25;
    # Earth curvature changes them by < 0.05% at this distance.
    ground, dg_dr = noise.ground_range_m(5000.0, 0.0, 3000.0)
    assert ground == pytest.approx(4000.0, rel=5e-4) and dg_dr == pytest.approx(1.25, rel=5e-4)
    model = noise.NoiseModel(np.array([40.0]), np.array([0.05]), np.zeros(1), np.array([0.0]))
    radial = np.array([[0.0, 1.0]])
    along_radial = model.variance_along(np.zeros(1, int), radial, radial, np.array([5000.0]), np.array([3000.0]))
    across = model.variance_along(np.zeros(1, int), np.array([[1.0, 0.0]]), radial, np.array([5000.0]),
                                  np.array([3000.0]))
    assert along_radial[0] == pytest.approx((40.0 * 1.25) ** 2, rel=1e-3)                 # 2500 m^2
    assert across[0] == pytest.approx((4000.0 * np.radians(0.05)) ** 2, rel=1e-3)        # 12.18 m^2
    # Without heights the model is the slant-range one of before.
    flat = model.variance_along(np.zeros(1, int), radial, radial, np.array([5000.0]))
    assert flat[0] == pytest.approx(1600.0)
    # Far out at low elevation the projection tends to 1 (150 km, 10 km up: r/g = 1.0022 flat).
    _, far = noise.ground_range_m(150e3, 0.0, 10e3)
    assert 1.0 < far < 1.01


def test_the_stored_table_is_scipys_to_the_bit():
    from pipeline.estimate import chi2_table
    assert np.array_equal(np.load(chi2_table.PATH), chi2_table.make())


@pytest.mark.parametrize("q", [0.99, 0.999, 0.9999])
def test_the_tabulated_quantiles_equal_scipy_stats(q):
    from pipeline.estimate import chi2_table
    dof = np.r_[np.arange(1, chi2_table.MAX_DOF + 1), [7, 3, 1024, 1]]
    assert chi2_table.lookup(q, dof) is not None
    assert np.array_equal(noise.chi2_ratio(q, dof), chi2.ppf(q, dof) / dof)
    # Beyond the table, other quantiles and float dof: not tabulated, scipy computes them.
    assert chi2_table.lookup(q, np.array([3, chi2_table.MAX_DOF + 1])) is None
    assert chi2_table.lookup(q, dof.astype(float)) is None
    assert chi2_table.lookup(0.995, dof) is None


def test_the_runs_default_quantiles_are_tabulated():
    from pipeline.estimate import chi2_table, timing_fit
    from pipeline.settings import RunSettings
    assert {noise.TRIM_QUANTILE, RunSettings().straightness_p, timing_fit.GROUP_GATE_P} <= set(chi2_table.QUANTILES)
