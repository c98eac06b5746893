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
from scipy.optimize import nnls

MIN_GROUPS = 20
# Groups whose scatter exceeds the fit by this factor are left out of the next
# round: they are turns or carry outliers, not noise.
TRIM_RATIO = 4.0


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


def fit(radar, scatter_var, normal, radial, slant_m, n_radars: int, settings) -> NoiseModel:
    """Fit each radar's noise from per-group scatter about its own line (m^2, unbiased)."""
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
        A = np.stack([x1[sel], x2[sel]], -1)
        y = scatter_var[sel]
        keep = np.ones(sel.size, dtype=bool)
        coef = None
        for _ in range(4):
            if keep.sum() < MIN_GROUPS:
                break
            coef, _ = nnls(A[keep], y[keep])
            pred = A @ coef
            new_keep = y <= TRIM_RATIO * np.maximum(pred, 1e-6)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        if coef is None:
            continue
        # Floors keep a radar whose scatter is all quantisation from weights of infinity.
        sr[r] = max(np.sqrt(coef[0]), 1.0)
        sa[r] = max(np.degrees(np.sqrt(coef[1])), 1e-3)
        used[r] = int(keep.sum())
    return NoiseModel(sr, sa, used)
