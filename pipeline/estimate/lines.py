"""The lines of method stage 2, from per-group moments: pure numpy, no database.

A group is one radar's plots in one fragment.  From each group's centroid and
covariance (ECEF): each fragment's east-north-up frame at the mean point of
its plots; each radar's own line in it (its scatter about that line is what
the straightness gate tests); the fragment's mean line, the principal axis of
the pooled covariance of its used radar-centred plots, with the heading
``A = 0.5*atan2(2 s_ne, s_nn - s_ee)`` (clockwise from north) and the normal
``n = (sin A, -cos A)`` in (north, east); and every radar's cross-track
coordinate ``y = <c, n>``, so that ``D_ij = y_i - y_j``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import geodesy
from pipeline.estimate import noise
from pipeline.estimate.model import Network


@dataclass
class Groups:
    """Geometry of each group's corrected plots (G = fragment x radar), numpy arrays."""

    fid: np.ndarray            # (G,) fragment index
    radar: np.ndarray          # (G,) radar index
    n: np.ndarray              # (G,) plots left after correction
    ecef: np.ndarray           # (G, 3) centroid, ECEF m
    en: np.ndarray             # (G, 2) centroid in its fragment's frame (east, north), m
    cov: np.ndarray            # (G, 2, 2) covariance (east, north), population, m^2
    own_var: np.ndarray        # (G,) variance about the radar's own line (population), m^2
    own_normal: np.ndarray     # (G, 2) (east, north) normal of the radar's own line
    radial: np.ndarray         # (G, 2) (east, north) unit vector from the radar towards the centroid
    polar: np.ndarray          # (G, 3) centroid's (range_m, azimuth_deg, h_m) from its radar

    @property
    def dof(self) -> np.ndarray:
        """(G,) degrees of freedom of the scatter about the own line (plots - 2, at least 1)."""
        return np.maximum(self.n - 2, 1)

    @property
    def scatter_var(self) -> np.ndarray:
        """(G,) unbiased variance about the own line, m^2: what the gate and the noise fit test."""
        return self.own_var * self.n / self.dof


@dataclass
class Frames:
    """Each fragment's east-north-up frame at the mean point of its plots."""

    n_plots: np.ndarray        # (F,) plots
    ecef: np.ndarray           # (F, 3) mean point, ECEF m
    lla: np.ndarray            # (F, 3) the same as lat_deg, lon_deg, h_m
    basis: np.ndarray          # (F, 3, 3) rows: east, north, up unit vectors (ECEF)


@dataclass
class Lines:
    """Each fragment's mean line, from the pooled covariance of its radar-centred plots."""

    weight: np.ndarray         # (G,) plots of each group pooled (0: not pooled)
    weight_sum: np.ndarray     # (F,) their sum (tiny, not 0, when none)
    heading: np.ndarray        # (F,) rad, [0, pi), clockwise from north
    normal_en: np.ndarray      # (F, 2) (east, north) of n = (sin A, -cos A) in (north, east)
    direction_en: np.ndarray   # (F, 2) (east, north) of d = (sin A, cos A)
    var_along: np.ndarray      # (F,) pooled variance along the line, m^2
    var_cross: np.ndarray      # (F,) pooled variance across it, m^2


def group_moments(network: Network, g_radar, sums):
    """Plots (G,), centroid (G, 3) and population covariance (G, 3, 3) of each group, ECEF m.

    From the ten sums about each group's radar site that the alignment stage
    accumulates (x, y, z, their squares and cross products, the count).
    """
    g_n = sums[9].astype(np.int64)
    n = np.maximum(g_n, 1).astype(float)
    m = sums[0:3].T / n[:, None]
    ref = network.frames.ecef[g_radar] if len(g_radar) else np.zeros((0, 3))
    cxx = sums[3] / n - m[:, 0] ** 2
    cyy = sums[4] / n - m[:, 1] ** 2
    czz = sums[5] / n - m[:, 2] ** 2
    cxy = sums[6] / n - m[:, 0] * m[:, 1]
    cxz = sums[7] / n - m[:, 0] * m[:, 2]
    cyz = sums[8] / n - m[:, 1] * m[:, 2]
    cov = np.stack([np.stack([cxx, cxy, cxz], -1), np.stack([cxy, cyy, cyz], -1),
                    np.stack([cxz, cyz, czz], -1)], -2)
    return g_n, ref + m, cov


def fragment_frames(g_fid, g_n, g_ecef, n_frag: int) -> Frames:
    """ENU frame of each fragment at the mean point of all its plots."""
    n_plots = np.bincount(g_fid, weights=g_n, minlength=n_frag)
    f_ecef = np.stack([np.bincount(g_fid, weights=g_ecef[:, k] * g_n, minlength=n_frag) for k in range(3)],
                      -1) / np.maximum(n_plots, 1)[:, None]
    lat, lon, h = geodesy.ecef_to_geodetic(f_ecef[:, 0], f_ecef[:, 1], f_ecef[:, 2])
    east, north, up = geodesy.enu_basis(lat, lon)
    return Frames(n_plots=n_plots, ecef=f_ecef, lla=np.stack([lat, lon, h], -1),
                  basis=np.stack([east, north, up], axis=1))


def group_geometry(network: Network, g_fid, g_radar, g_n, g_ecef, g_cov_ecef, frames: Frames) -> Groups:
    """Each group in its fragment's (east, north) frame: centroid, covariance, own line, radial direction."""
    horizontal = frames.basis[:, :2, :][g_fid]            # (G, 2, 3): east, north rows
    en = np.einsum("gij,gj->gi", horizontal, g_ecef - frames.ecef[g_fid])
    cov = np.einsum("gij,gjk,glk->gil", horizontal, g_cov_ecef, horizontal)
    own_var, own_normal = own_line(cov)
    site_en = np.einsum("gij,gj->gi", horizontal, network.frames.ecef[g_radar] - frames.ecef[g_fid])
    radial = en - site_en
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1), 1.0)[:, None]
    polar = np.stack(polar_of(network, g_radar, g_ecef), -1) if len(g_radar) else np.zeros((0, 3))
    return Groups(fid=g_fid, radar=g_radar, n=g_n, ecef=g_ecef, en=en, cov=cov, own_var=own_var,
                  own_normal=own_normal, radial=radial, polar=polar)


def own_line(cov):
    """A radar's own line in a fragment, from its (G, 2, 2) east-north covariance.

    Returns the variance about the line (smallest eigenvalue, m^2) and the
    line's (east, north) unit normal (its eigenvector).
    """
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    half_tr = 0.5 * (a + c)
    rad = np.sqrt(np.maximum(0.25 * (a - c) ** 2 + b * b, 0.0))
    theta = 0.5 * np.arctan2(2.0 * b, a - c)               # major axis angle from east
    return np.maximum(half_tr - rad, 0.0), np.stack([-np.sin(theta), np.cos(theta)], -1)


def polar_of(network: Network, idx, ecef):
    """(range_m, azimuth_deg, h_m) of ECEF points as seen by radars ``idx``."""
    o = network.frames.ecef[idx]
    d = ecef - o
    e, n = network.frames.east[idx], network.frames.north[idx]
    de = np.einsum("gi,gi->g", d, e)
    dn = np.einsum("gi,gi->g", d, n)
    rng = np.linalg.norm(d, axis=1)
    az = np.mod(np.degrees(np.arctan2(de, dn)), 360.0)
    h = geodesy.ellipsoid_height(ecef[:, 0], ecef[:, 1], ecef[:, 2])
    return rng, az, h


def mean_lines(groups: Groups, g_pooled, n_frag: int) -> Lines:
    """Heading of each fragment's line from the pooled covariance of its radar-centred plots.

    ``g_pooled`` (bool per group): the groups that make the line.

    The heading is in [0, pi); the normal follows it, so the sign of D is
    defined by the reported heading (n = (sin A, -cos A) in (north, east)).
    """
    fid, cov = groups.fid, groups.cov
    w = np.where(g_pooled, groups.n, 0).astype(float)
    wsum = np.maximum(np.bincount(fid, weights=w, minlength=n_frag), 1e-300)
    s_ee = np.bincount(fid, weights=w * cov[:, 0, 0], minlength=n_frag) / wsum
    s_nn = np.bincount(fid, weights=w * cov[:, 1, 1], minlength=n_frag) / wsum
    s_ne = np.bincount(fid, weights=w * cov[:, 0, 1], minlength=n_frag) / wsum
    heading = np.mod(0.5 * np.arctan2(2.0 * s_ne, s_nn - s_ee), np.pi)
    normal_en = np.stack([-np.cos(heading), np.sin(heading)], -1)
    direction_en = np.stack([np.sin(heading), np.cos(heading)], -1)
    var_along = (direction_en[:, 0] ** 2 * s_ee + direction_en[:, 1] ** 2 * s_nn
                 + 2 * direction_en[:, 0] * direction_en[:, 1] * s_ne)
    var_cross = (normal_en[:, 0] ** 2 * s_ee + normal_en[:, 1] ** 2 * s_nn
                 + 2 * normal_en[:, 0] * normal_en[:, 1] * s_ne)
    return Lines(weight=w, weight_sum=wsum, heading=heading, normal_en=normal_en, direction_en=direction_en,
                 var_along=var_along, var_cross=var_cross)


def cross_track(groups: Groups, lines: Lines, noise_model: noise.NoiseModel):
    """Per group: cross-track coordinate y = <c, n> (m), its standard deviation (m), along-track variance (m^2).

    The variance of y is the centroid's noise across the line plus the
    heading's uncertainty times the centroid's along-track distance from the
    pooled centre.
    """
    fid, en, w, wsum = groups.fid, groups.en, lines.weight, lines.weight_sum
    n_frag = len(wsum)
    nf, df = lines.normal_en[fid], lines.direction_en[fid]
    slant = groups.polar[:, 0]
    g_y = np.einsum("gi,gi->g", en, nf)
    height = groups.polar[:, 2]          # projects the noise at elevation (noise.NoiseModel)
    var_cross = noise_model.variance_along(groups.radar, nf, groups.radial, slant, height)
    var_along = noise_model.variance_along(groups.radar, df, groups.radial, slant, height)
    c_bar = np.stack([np.bincount(fid, weights=w * en[:, k], minlength=n_frag) for k in range(2)], -1) \
        / wsum[:, None]
    along = np.einsum("gi,gi->g", en - c_bar[fid], df)
    var_perp_f = np.bincount(fid, weights=w * var_cross, minlength=n_frag) / wsum
    var_heading = var_perp_f / (wsum * np.maximum(lines.var_along, 1.0))
    g_sigma_y = np.sqrt(var_cross / np.maximum(groups.n, 1) + along ** 2 * var_heading[fid])
    return g_y, g_sigma_y, var_along
