"""Per-radar measurement-noise model, estimated from the data.

A plot's random error is slant-range noise ``s_r`` along the radial direction
and azimuth noise ``s_az`` across it.  On the ground (where the plots are
compared) they are ``s_r * dg/dr`` (about ``s_r * r / g`` at elevation, r the
slant and g the ground range) and ``g * s_az``, so along a unit horizontal
direction v the variance is ``(s_r dg/dr)^2 (v.u_r)^2 + (g s_az)^2 (v.u_t)^2``.
The scatter of each radar's plots about its own line in every fragment
measures this along the line's normal; a per-radar fit over all fragments,
weighted by each group's chi-square variance, gives ``s_r`` and ``s_az``.
A weak prior (the settings' nominal noise, worth a small fraction of one
group) replaces a floor: where a radar's azimuth noise hides its range noise
the data say nothing and the prior gives a finite, sensible value, while a
radar with 40 m of range noise is estimated at 40 m.  The model drives the
straightness gate and the weights of the solver, so no noise figure has to
be typed in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.estimate import chi2_table

MIN_GROUPS = 20
EARTH_RADIUS_M = 6_371_000.0            # mean radius: ground ranges for the noise projection
# A group whose scatter exceeds the fit beyond this chi-square quantile is left
# out of the next round: it is a (partial) turn or carries outliers, not noise.
# Rounds repeat until the kept set settles, so the first, inflated fit does
# not decide.  Trimming at 0.99 biases the variance low by about 1%.
TRIM_QUANTILE = 0.99
MAX_ROUNDS = 12
# The prior: each variance's nominal value with a standard deviation of
# PRIOR_SPREAD times it (a factor of ~2 in the noise either way is all it
# claims); against one group of 20 plots seeing that variance alone it weighs
# about 1/(10 PRIOR_SPREAD^2) as much.
PRIOR_SPREAD = 1.0
# Quantisation of ASTERIX plots (range 1/256 NM, azimuth 360/2^16 deg) is
# noise every plot has, sqrt(LSB^2 / 12): the least a fit may return (2.1 m,
# 0.0016 deg), far below any real radar's noise, so it never binds on one.
RANGE_QUANTISATION_M = 1852.0 / 256 / np.sqrt(12.0)
AZIMUTH_QUANTISATION_DEG = 360.0 / 65536 / np.sqrt(12.0)
# chi2_ratio looks integer dof up in a table up to this size (8 MB); beyond, by np.unique.
MAX_TABLE_DOF = 1 << 20


@dataclass
class NoiseModel:
    range_noise_m: np.ndarray       # (R,) one-sigma slant-range noise, m
    azimuth_noise_deg: np.ndarray   # (R,) one-sigma azimuth noise, deg
    n_groups: np.ndarray            # (R,) fragments the fit used (0: nominal values)
    site_h_m: np.ndarray | None = None   # (R,) radar heights above the ellipsoid, m (None: flat, slant = ground)

    def variance_along(self, radar, v, radial, slant_m, height_m=None, projected=None, scales=None):
        """Modelled per-plot error variance (m^2) on the ground along unit vectors ``v`` (east, north).

        ``v``: (G, 2), or its east and north components as two (G,) arrays;
        ``radial``: unit (east, north) vectors from the radar; ``slant_m`` its
        slant ranges; ``height_m`` (optional, with ``site_h_m`` known) the
        targets' heights above the ellipsoid, for the projection at elevation.
        ``projected``: :meth:`projection_of` the same points, and ``scales``:
        :meth:`ground_scales` of them, when the caller has them (several
        directions at the same points need them once; the same numbers).
        """
        ve, vn = (v[:, 0], v[:, 1]) if isinstance(v, np.ndarray) else v
        vr = ve * radial[:, 0] + vn * radial[:, 1]
        vt2 = np.maximum(1.0 - vr * vr, 0.0)
        if scales is None:
            scales = self.ground_scales(radar, projected if projected is not None
                                        else self.projection_of(radar, slant_m, height_m))
        sr2, sa2 = scales
        return sr2 * vr * vr + sa2 * vt2

    def ground_scales(self, radar, projected):
        """Per point: (range noise times d(ground)/d(slant))^2 and (azimuth noise times ground range)^2, m^2.

        ``projected``: :meth:`projection_of` the points; the variance along the
        radial and across it, what :meth:`variance_along` weighs by direction.
        """
        ground, dg_dr = projected
        sr = self.range_noise_m[radar] * dg_dr
        sa = np.radians(self.azimuth_noise_deg[radar]) * ground
        return sr * sr, sa * sa

    def projection_of(self, radar, slant_m, height_m=None):
        """(ground range m, d(ground)/d(slant)) of targets seen by ``radar`` in this model's frame (:func:`projection`)."""
        return projection(slant_m, None if self.site_h_m is None else self.site_h_m[radar], height_m)


def projection(slant_m, site_h_m=None, height_m=None):
    """(ground range m, d(ground)/d(slant)); without heights the slant range itself and 1."""
    slant_m = np.asarray(slant_m, dtype=float)
    if site_h_m is None or height_m is None:
        return slant_m, np.ones_like(slant_m)
    return ground_range_m(slant_m, site_h_m, height_m)


def ground_range_m(slant_m, site_h_m, target_h_m):
    """Ground range (m, along a sphere of the mean Earth radius) and d(ground)/d(slant) of a target.

    ``slant_m``: radar-to-target slant range; ``site_h_m`` and ``target_h_m``:
    heights above the ellipsoid (m).  A slant-range error dr moves the placed
    plot by dr * d(ground)/d(slant) (about r/g) on the ground; an azimuth
    error da moves it by g * da across.
    """
    r = np.asarray(slant_m, dtype=float)
    a = EARTH_RADIUS_M + np.asarray(site_h_m, dtype=float)
    b = EARTH_RADIUS_M + np.asarray(target_h_m, dtype=float)
    cos_t = np.clip((a * a + b * b - r * r) / (2.0 * a * b), -1.0, 1.0)
    theta = np.arccos(cos_t)
    ground = EARTH_RADIUS_M * theta
    # Near the vertical (cone of silence) g -> 0: cap the factor where ground < 1 m.
    sin_t = np.maximum(np.sin(theta), 1.0 / EARTH_RADIUS_M)
    return ground, EARTH_RADIUS_M * r / (a * b * sin_t)


def _wls2(a11, a12, a22, b1, b2, prior, prior_w):
    """Non-negative (c1, c2) minimising sum w (y - c1 x1 - c2 x2)^2 + sum prior_w (c - prior)^2.

    From the weighted sums ``a11 = sum w x1^2``, ``a12 = sum w x1 x2``,
    ``a22``, ``b1 = sum w x1 y`` and ``b2 = sum w x2 y``.
    """
    a11, a22 = a11 + prior_w[0], a22 + prior_w[1]
    b1, b2 = b1 + prior_w[0] * prior[0], b2 + prior_w[1] * prior[1]
    det = a11 * a22 - a12 * a12
    c1 = (a22 * b1 - a12 * b2) / det
    c2 = (a11 * b2 - a12 * b1) / det
    if c1 >= 0 and c2 >= 0:
        return np.array([c1, c2])
    # The optimum is on a boundary: one coefficient at zero, the other fitted alone.
    if c1 < 0:
        return np.array([0.0, max(b2 / a22, 0.0)])
    return np.array([max(b1 / a11, 0.0), 0.0])


def chi2_ratio(q: float, dof) -> np.ndarray:
    """``chi2.ppf(q, dof) / dof`` for integer dof arrays, computed once per distinct dof.

    The chi-square quantile is ``2 * gammaincinv(dof / 2, q)``, which is how
    scipy.stats computes it (same bits), without importing scipy.stats (about
    a second at start-up).  The run's own quantiles at the dof groups have
    come from a table of scipy's values (:mod:`pipeline.estimate.chi2_table`):
    a run then imports no scipy.special either.
    """
    dof = np.asarray(dof)
    tabulated = chi2_table.lookup(q, dof)
    if tabulated is not None:
        return tabulated
    from scipy.special import gammaincinv
    if dof.size and dof.dtype.kind in "iu" and 0 < dof.min() and dof.max() <= MAX_TABLE_DOF:
        # A lookup table over 1..max(dof): no sort of the (G,) array, which np.unique needs.
        values = np.flatnonzero(np.bincount(dof.ravel()))
        table = np.zeros(int(values[-1]) + 1)
        table[values] = 2.0 * gammaincinv(values / 2, q) / values
        return table[dof]
    values, inverse = np.unique(dof, return_inverse=True)
    return (2.0 * gammaincinv(values / 2, q) / values)[inverse].reshape(dof.shape)


def fit(radar, scatter_var, normal, radial, slant_m, n_radars: int, settings, dof=None,
        height_m=None, site_h_m=None, projected=None, select=None) -> NoiseModel:
    """Fit each radar's noise from per-group scatter about its own line (m^2, unbiased).

    ``dof`` (per group: plots - 2) sets each group's chi-square variance
    (weight) and trimming threshold; ``height_m`` (per group, above the
    ellipsoid) with ``site_h_m`` (per radar) projects the noise at elevation;
    ``projected``: that projection, :func:`projection`, when the caller has it;
    ``select`` (optional, bool per group): fit over these groups only, as if
    the arrays held only them (the caller need not gather each input).
    """
    radar = np.asarray(radar)
    if dof is None:
        dof = np.full(len(radar), 10)
    prior = np.array([float(settings.nominal_range_noise_m) ** 2,
                      np.radians(float(settings.nominal_azimuth_noise_deg)) ** 2])
    prior_w = 1.0 / (PRIOR_SPREAD * prior) ** 2
    sr = np.full(n_radars, float(settings.nominal_range_noise_m))
    sa = np.full(n_radars, float(settings.nominal_azimuth_noise_deg))
    used = np.zeros(n_radars, dtype=np.int64)
    if projected is None:
        projected = projection(slant_m, None if site_h_m is None else np.asarray(site_h_m, dtype=float)[radar],
                               height_m)
    ground, dg_dr = projected
    vr = normal[:, 0] * radial[:, 0] + normal[:, 1] * radial[:, 1]
    x1 = vr * vr * dg_dr * dg_dr
    x2 = np.maximum(1.0 - vr * vr, 0.0) * ground * ground
    # Each radar's groups as contiguous slices (a stable radix sort of the small
    # radar indices), and the five products the weighted sums need as the rows
    # of one block: a round is then one einsum pass over the radar's groups
    # instead of a boolean gather and a sum per product.
    rows = np.arange(len(radar)) if select is None else np.flatnonzero(select)
    order = rows[np.argsort(radar[rows].astype(np.int16 if n_radars < 2 ** 15 else np.int64), kind="stable")]
    bounds = np.searchsorted(radar[order], np.arange(n_radars + 1))
    x1, x2, y = x1[order], x2[order], np.asarray(scatter_var, dtype=float)[order]
    dof = np.maximum(np.asarray(dof)[order], 1)
    limit = chi2_ratio(TRIM_QUANTILE, dof)
    products = np.stack([x1 * x1, x1 * x2, x2 * x2, x1 * y, x2 * y])
    for r in range(n_radars):
        lo, hi = bounds[r], bounds[r + 1]
        if hi - lo < MIN_GROUPS:
            continue
        a1, a2, yr, lim, k, block = x1[lo:hi], x2[lo:hi], y[lo:hi], limit[lo:hi], dof[lo:hi], products[:, lo:hi]
        half_k = k / 2.0                               # exact: k/(2 p^2) = (k/2)/p^2 to the bit
        keep = np.ones(hi - lo, dtype=bool)
        coef = None
        pred = np.maximum(prior[0] * a1 + prior[1] * a2, 1e-6)   # first weights: the nominal noise
        for _ in range(MAX_ROUNDS):
            if np.count_nonzero(keep) < MIN_GROUPS:
                break
            # Each group's scatter is its variance times chi2(dof)/dof: variance 2 pred^2/dof.
            w = half_k / (pred * pred)
            w *= keep
            new = _wls2(*np.einsum("ij,j->i", block, w), prior, prior_w)
            pred = new[0] * a1 + new[1] * a2
            np.maximum(pred, 1e-6, out=pred)           # the floor both the gate and the next weights use
            new_keep = yr <= lim * pred
            # np.allclose(new, coef, rtol=1e-4), on the two scalars.
            settled = (coef is not None and abs(new[0] - coef[0]) <= 1e-8 + 1e-4 * abs(coef[0])
                       and abs(new[1] - coef[1]) <= 1e-8 + 1e-4 * abs(coef[1]) and np.array_equal(new_keep, keep))
            coef, keep = new, new_keep
            if settled:
                break
        if coef is None:
            continue
        sr[r] = max(np.sqrt(coef[0]), RANGE_QUANTISATION_M)
        sa[r] = max(np.degrees(np.sqrt(coef[1])), AZIMUTH_QUANTISATION_DEG)
        used[r] = np.count_nonzero(keep)
    return NoiseModel(sr, sa, used, site_h_m if site_h_m is None else np.asarray(site_h_m, dtype=float))
