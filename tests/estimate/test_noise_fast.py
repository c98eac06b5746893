"""The noise fit's fast paths against the forms they replaced (kept here as references)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import gammaincinv

from pipeline.estimate import noise


class _Settings:
    nominal_range_noise_m = 60.0
    nominal_azimuth_noise_deg = 0.1


def _reference_chi2_ratio(q, dof):
    """chi2_ratio as it was: a sort of the whole array by np.unique."""
    dof = np.asarray(dof)
    values, inverse = np.unique(dof, return_inverse=True)
    return (2.0 * gammaincinv(values / 2, q) / values)[inverse].reshape(dof.shape)


def _reference_wls2(x1, x2, y, w, prior, prior_w):
    dot = (lambda a, b: float(np.einsum("i,i,i->", w, a, b)))
    a11, a12, a22 = dot(x1, x1) + prior_w[0], dot(x1, x2), dot(x2, x2) + prior_w[1]
    b1, b2 = dot(x1, y) + prior_w[0] * prior[0], dot(x2, y) + prior_w[1] * prior[1]
    det = a11 * a22 - a12 * a12
    c1, c2 = (a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det
    if c1 >= 0 and c2 >= 0:
        return np.array([c1, c2])
    if c1 < 0:
        return np.array([0.0, max(b2 / a22, 0.0)])
    return np.array([max(b1 / a11, 0.0), 0.0])


def _reference_fit(radar, scatter_var, normal, radial, slant_m, n_radars, settings, dof, height_m, site_h_m):
    """noise.fit as it was: per radar, boolean gathers of the kept groups and one einsum per sum."""
    dof = np.maximum(np.asarray(dof), 1)
    limit = _reference_chi2_ratio(noise.TRIM_QUANTILE, dof)
    prior = np.array([settings.nominal_range_noise_m ** 2, np.radians(settings.nominal_azimuth_noise_deg) ** 2])
    prior_w = 1.0 / (noise.PRIOR_SPREAD * prior) ** 2
    sr = np.full(n_radars, float(settings.nominal_range_noise_m))
    sa = np.full(n_radars, float(settings.nominal_azimuth_noise_deg))
    used = np.zeros(n_radars, dtype=np.int64)
    ground, dg_dr = noise.projection(slant_m, site_h_m[radar], height_m)
    vr = normal[:, 0] * radial[:, 0] + normal[:, 1] * radial[:, 1]
    x1 = vr * vr * dg_dr * dg_dr
    x2 = np.maximum(1.0 - vr * vr, 0.0) * ground * ground
    for r in range(n_radars):
        sel = np.flatnonzero(radar == r)
        if sel.size < noise.MIN_GROUPS:
            continue
        a1, a2, y, lim, k = x1[sel], x2[sel], scatter_var[sel], limit[sel], dof[sel]
        keep, coef = np.ones(sel.size, dtype=bool), None
        pred = prior[0] * a1 + prior[1] * a2
        for _ in range(noise.MAX_ROUNDS):
            if keep.sum() < noise.MIN_GROUPS:
                break
            w = k / (2.0 * np.maximum(pred, 1e-6) ** 2)
            new = _reference_wls2(a1[keep], a2[keep], y[keep], w[keep], prior, prior_w)
            pred = new[0] * a1 + new[1] * a2
            new_keep = y <= lim * np.maximum(pred, 1e-6)
            settled = coef is not None and np.array_equal(new_keep, keep) and np.allclose(new, coef, rtol=1e-4)
            coef, keep = new, new_keep
            if settled:
                break
        if coef is None:
            continue
        sr[r] = max(np.sqrt(coef[0]), noise.RANGE_QUANTISATION_M)
        sa[r] = max(np.degrees(np.sqrt(coef[1])), noise.AZIMUTH_QUANTISATION_DEG)
        used[r] = int(keep.sum())
    return sr, sa, used


def _network_groups(seed, n=4000, n_radars=7):
    """Interleaved groups of radars with different noise, a share of turns (inflated scatter), varied dof."""
    rng = np.random.default_rng(seed)
    radar = rng.integers(0, n_radars - 1, n)          # the last radar has no groups
    radar[:10] = n_radars - 2                          # ... and one more with only a few
    radar[10:] = np.where(radar[10:] == n_radars - 2, 0, radar[10:])
    ang, rad = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
    normal = np.stack([np.cos(ang), np.sin(ang)], -1)
    radial = np.stack([np.sin(rad), np.cos(rad)], -1)
    slant = rng.uniform(20e3, 250e3, n)
    height = rng.uniform(1000.0, 12000.0, n)
    site_h = rng.uniform(0.0, 500.0, n_radars)
    true = noise.NoiseModel(rng.uniform(10.0, 80.0, n_radars), rng.uniform(0.02, 0.2, n_radars),
                            np.zeros(n_radars), site_h)
    dof = rng.integers(3, 60, n)
    var = true.variance_along(radar, normal, radial, slant, height)
    scatter = var * rng.chisquare(dof) / dof
    scatter[rng.random(n) < 0.05] *= 30.0               # turns: trimmed
    return dict(radar=radar, scatter_var=scatter, normal=normal, radial=radial, slant_m=slant,
                n_radars=n_radars, settings=_Settings(), dof=dof, height_m=height, site_h_m=site_h)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_equals_the_per_radar_gather_form(seed):
    g = _network_groups(seed)
    got = noise.fit(**g)
    sr, sa, used = _reference_fit(**g)
    assert np.array_equal(got.n_groups, used)
    assert used[-1] == 0 and used[-2] == 0 and (used[:-2] > 3000 / 6).all()
    np.testing.assert_allclose(got.range_noise_m, sr, rtol=1e-12)
    np.testing.assert_allclose(got.azimuth_noise_deg, sa, rtol=1e-12)
    # Radars left without a fit keep the nominal noise.
    assert got.range_noise_m[-1] == _Settings.nominal_range_noise_m


@pytest.mark.parametrize("q", [0.99, 0.999])
def test_chi2_ratio_table_equals_the_sorted_form_bit_for_bit(q):
    rng = np.random.default_rng(3)
    dof = rng.integers(1, 400, (50, 40))
    assert np.array_equal(noise.chi2_ratio(q, dof), _reference_chi2_ratio(q, dof))
    # Beyond the table and for float dof: the sorted form itself.
    big = np.array([3, noise.MAX_TABLE_DOF + 1, 3])
    assert np.array_equal(noise.chi2_ratio(q, big), _reference_chi2_ratio(q, big))
    assert np.array_equal(noise.chi2_ratio(q, dof.astype(float)), _reference_chi2_ratio(q, dof))


def test_variance_along_with_the_projection_given_equals_it_computed():
    g = _network_groups(4, n=500)
    model = noise.fit(**g)
    args = (g["radar"], g["normal"], g["radial"], g["slant_m"], g["height_m"])
    projected = model.projection_of(g["radar"], g["slant_m"], g["height_m"])
    assert np.array_equal(model.variance_along(*args, projected=projected), model.variance_along(*args))
    # A flat model (no site heights): slant = ground, the same with or without.
    flat = noise.NoiseModel(model.range_noise_m, model.azimuth_noise_deg, model.n_groups)
    ground, dg_dr = flat.projection_of(g["radar"], g["slant_m"], g["height_m"])
    assert np.array_equal(ground, g["slant_m"]) and (dg_dr == 1.0).all()
    # The fit given its projection is the fit computing it.
    site = g["site_h_m"][g["radar"]]
    again = noise.fit(**g, projected=noise.projection(g["slant_m"], site, g["height_m"]))
    assert np.array_equal(again.range_noise_m, model.range_noise_m)


def test_fit_over_a_selection_equals_the_fit_of_the_gathered_groups():
    g = _network_groups(5)
    select = np.random.default_rng(6).random(len(g["radar"])) < 0.7
    got = noise.fit(**g, select=select)
    per_group = ("radar", "scatter_var", "normal", "radial", "slant_m", "dof", "height_m")
    gathered = noise.fit(**{k: (v[select] if k in per_group else v) for k, v in g.items()})
    assert np.array_equal(got.n_groups, gathered.n_groups) and gathered.n_groups[:-2].min() > 300
    assert np.array_equal(got.range_noise_m, gathered.range_noise_m)
    assert np.array_equal(got.azimuth_noise_deg, gathered.azimuth_noise_deg)
