"""Per-radar measurement-noise model, estimated from the data.

A plot's random error is range noise along the radial direction and azimuth
noise across it (slant range x azimuth noise).  Along a unit horizontal
direction v its variance is ``s_r^2 (v.u_r)^2 + (r s_az)^2 (v.u_t)^2``.  The
scatter of each radar's plots about its own line in every fragment measures
this along the line's normal; a per-radar non-negative least-squares fit
over all fragments gives ``s_r`` and ``s_az``.  It drives the straightness
gate and the weights of the solver, so no noise figure has to be typed in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import gammaincinv

MIN_GROUPS = 20
EARTH_RADIUS_M = 6_371_000.0            # mean radius: ground ranges for the noise projection
# A group whose scatter exceeds the fit beyond this chi-square quantile is left
# out of the next round: it is a (partial) turn or carries outliers, not noise.
# Rounds repeat until the kept set settles, so the first, inflated fit does
# not decide.  Trimming at 0.99 biases the variance low by about 1%.
TRIM_QUANTILE = 0.99
MAX_ROUNDS = 12
# Where a radar's azimuth noise hides its range noise the fit returns ~0; a
# floor of a few resolution cells keeps such groups from getting near-infinite
# weight (ASTERIX range resolution is 7.2 m, azimuth 0.0055 deg).
RANGE_NOISE_FLOOR_M = 15.0
AZIMUTH_NOISE_FLOOR_DEG = 0.01


@dataclass
class NoiseModel:
    range_noise_m: np.ndarray       # (R,) one-sigma range noise
    azimuth_noise_deg: np.ndarray   # (R,) one-sigma azimuth noise
    n_groups: np.ndarray            # (R,) fragments the fit used (0: nominal values)

    def variance_along(self, radar, v, radial, slant_m):
        """Modelled per-plot error variance (m^2) along unit vectors ``v`` (east, north)."""
        vr = v[:, 0] * radial[:, 0] + v[:, 1] * radial[:, 1]
        vt2 = np.maximum(1.0 - vr * vr, 0.0)
        sr = self.range_noise_m[radar]
        sa = np.radians(self.azimuth_noise_deg[radar]) * slant_m
        return sr * sr * vr * vr + sa * sa * vt2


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


def _nnls2(x1, x2, y):
    """Non-negative least squares y ~ c1*x1 + c2*x2, in closed form (contiguous 1-D arrays)."""
    # einsum, not np.dot: OpenBLAS's threaded ddot stalls on a loaded 2-core machine.
    dot = (lambda a, b: float(np.einsum("i,i->", a, b)))
    a11, a12, a22 = dot(x1, x1), dot(x1, x2), dot(x2, x2)
    b1, b2 = dot(x1, y), dot(x2, y)
    det = a11 * a22 - a12 * a12
    if det > 0:
        c1 = (a22 * b1 - a12 * b2) / det
        c2 = (a11 * b2 - a12 * b1) / det
        if c1 >= 0 and c2 >= 0:
            return np.array([c1, c2])
    # The optimum is on a boundary: the better of the two one-column fits.
    c1 = max(b1 / a11, 0.0) if a11 > 0 else 0.0
    c2 = max(b2 / a22, 0.0) if a22 > 0 else 0.0
    r1 = np.sum((y - x1 * c1) ** 2)
    r2 = np.sum((y - x2 * c2) ** 2)
    return np.array([c1, 0.0]) if r1 <= r2 else np.array([0.0, c2])


def chi2_ratio(q: float, dof) -> np.ndarray:
    """``chi2.ppf(q, dof) / dof`` for integer dof arrays, computed once per distinct dof.

    The chi-square quantile is ``2 * gammaincinv(dof / 2, q)``, which is how
    scipy.stats computes it (same bits), without importing scipy.stats (about
    a second at start-up).
    """
    dof = np.asarray(dof)
    values, inverse = np.unique(dof, return_inverse=True)
    return (2.0 * gammaincinv(values / 2, q) / values)[inverse].reshape(dof.shape)


def fit(radar, scatter_var, normal, radial, slant_m, n_radars: int, settings, dof=None) -> NoiseModel:
    """Fit each radar's noise from per-group scatter about its own line (m^2, unbiased).

    ``dof`` (per group: plots - 2) sets the trimming threshold of each group.
    """
    if dof is None:
        dof = np.full(len(radar), 10)
    limit = chi2_ratio(TRIM_QUANTILE, dof)
    sr = np.full(n_radars, float(settings.nominal_range_noise_m))
    sa = np.full(n_radars, float(settings.nominal_azimuth_noise_deg))
    used = np.zeros(n_radars, dtype=np.int64)
    vr = normal[:, 0] * radial[:, 0] + normal[:, 1] * radial[:, 1]
    x1 = vr * vr
    x2 = np.maximum(1.0 - x1, 0.0) * slant_m * slant_m
    order = np.argsort(radar, kind="stable")
    bounds = np.searchsorted(radar[order], np.arange(n_radars + 1))
    for r in range(n_radars):
        sel = order[bounds[r]:bounds[r + 1]]
        if sel.size < MIN_GROUPS:
            continue
        a1, a2, y, lim = x1[sel], x2[sel], scatter_var[sel], limit[sel]
        keep = np.ones(sel.size, dtype=bool)
        coef = None
        for _ in range(MAX_ROUNDS):
            if keep.sum() < MIN_GROUPS:
                break
            coef = _nnls2(a1[keep], a2[keep], y[keep])
            pred = coef[0] * a1 + coef[1] * a2
            new_keep = y <= lim * np.maximum(pred, 1e-6)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        if coef is None:
            continue
        sr[r] = max(np.sqrt(coef[0]), RANGE_NOISE_FLOOR_M)
        sa[r] = max(np.degrees(np.sqrt(coef[1])), AZIMUTH_NOISE_FLOOR_DEG)
        used[r] = int(keep.sum())
    return NoiseModel(sr, sa, used)
