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

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pipeline import geodesy
from pipeline.estimate import noise
from pipeline.estimate.compute import COMPUTE_THREADS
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

    # Cached: the noise fit and the gate both read them.
    @cached_property
    def dof(self) -> np.ndarray:
        """(G,) degrees of freedom of the scatter about the own line (plots - 2, at least 1)."""
        return np.maximum(self.n - 2, 1)

    @cached_property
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


@dataclass
class CovarianceSums:
    """The covariance of :func:`group_moments` left as its sums: :func:`group_geometry` forms it block by block.

    ``sums`` (10, G) as :func:`group_moments` reads them; ``n`` (G,) the
    plots as floats (at least 1); ``m`` (3, G) the site-relative centroids, m.
    """

    sums: np.ndarray
    n: np.ndarray
    m: np.ndarray

    def components(self, rows=slice(None)):
        """The six components (xx, yy, zz, xy, xz, yz), m^2, of groups ``rows`` (a slice)."""
        return _covariance(self.sums[:, rows], self.n[rows], self.m[:, rows])


def _covariance(sums, n, m):
    return (sums[3] / n - m[0] ** 2, sums[4] / n - m[1] ** 2, sums[5] / n - m[2] ** 2,
            sums[6] / n - m[0] * m[1], sums[7] / n - m[0] * m[2], sums[8] / n - m[1] * m[2])


def group_moments(network: Network, g_radar, sums, site_relative: bool = False, deferred: bool = False):
    """Plots (G,), centroid (G, 3) and population covariance of each group, ECEF m.

    From the ten sums about each group's radar site that the alignment stage
    accumulates (x, y, z, their squares and cross products, the count).  The
    covariance is its six distinct components (xx, yy, zz, xy, xz, yz), each
    (G,), m^2: :func:`group_geometry` projects them without forming the
    (G, 3, 3) stack.  ``site_relative``: also return the centroid relative to
    its radar's site as three (G,) rows, ECEF m (``site_rel`` of
    :func:`group_geometry`), before adding the site rounds it.  ``deferred``:
    the covariance as :class:`CovarianceSums` (the same numbers, formed in
    :func:`group_geometry`'s blocks, where they stay in cache).
    """
    g_n = sums[9].astype(np.int64)
    n = np.maximum(g_n, 1).astype(float)
    m = sums[0:3] / n                                       # (3, G) site-relative centroid
    ref = network.frames.ecef[g_radar] if len(g_radar) else np.zeros((0, 3))
    cov = CovarianceSums(sums, n, m) if deferred else _covariance(sums, n, m)
    return (g_n, ref + m.T, cov, m) if site_relative else (g_n, ref + m.T, cov)


def fragment_frames(g_fid, g_n, g_ecef, n_frag: int) -> Frames:
    """ENU frame of each fragment at the mean point of all its plots."""
    n_plots = np.bincount(g_fid, weights=g_n, minlength=n_frag)
    f_ecef = np.stack([np.bincount(g_fid, weights=g_ecef[:, k] * g_n, minlength=n_frag) for k in range(3)],
                      -1) / np.maximum(n_plots, 1)[:, None]
    lat, lon, h, basis = geodesy.geodetic_frame(f_ecef[:, 0], f_ecef[:, 1], f_ecef[:, 2])
    return Frames(n_plots=n_plots, ecef=f_ecef, lla=np.stack([lat, lon, h], -1), basis=basis)


def _rows(a, idx=None):
    """The columns of an (N, 3) array as three contiguous (N,) arrays (rows ``idx`` of it, when given).

    Contiguous components: numpy's elementwise loops on strided columns of
    (N, 3) arrays (and einsum's generic ones) are several times slower, and
    so is fancy indexing of a 2-d array against three 1-d gathers.
    """
    t = np.ascontiguousarray(a.T)
    return t if idx is None else [c[idx] for c in t]


# Groups per block of group_geometry: its few dozen (B,) temporaries then stay in
# a core's L2 cache (2 MB) instead of streaming G-long arrays through memory.
GEOMETRY_BLOCK = 16384


def group_geometry(network: Network, g_fid, g_radar, g_n, g_ecef, g_cov_ecef, frames: Frames,
                   site_rel=None) -> Groups:
    """Each group in its fragment's (east, north) frame: centroid, covariance, own line, radial direction.

    ``g_cov_ecef``: the six components of :func:`group_moments` (or its :class:`CovarianceSums`); ``site_rel``
    (optional, from it too): each centroid minus its radar's site, three (G,)
    rows, ECEF m.  Every product is written out over contiguous arrays, block
    by block of :data:`GEOMETRY_BLOCK` groups (the same numbers as over all
    at once: each group's are its own).
    """
    n_groups = len(g_fid)
    gx, gy, gz = _rows(g_ecef)
    if site_rel is None:
        sx, sy, sz = _rows(network.frames.ecef, g_radar)
        site_rel = (gx - sx, gy - sy, gz - sz)
    # The frames' rows once, contiguous: each block gathers from them.
    frame_rows = (*_rows(frames.basis[:, 0, :]), *_rows(frames.basis[:, 1, :]), *_rows(frames.ecef))
    out = dict(en=np.empty((n_groups, 2)), cov=np.empty((n_groups, 2, 2)), own_var=np.empty(n_groups),
               own_normal=np.empty((n_groups, 2)), radial=np.empty((n_groups, 2)), polar=np.empty((n_groups, 3)))
    cov_of = (g_cov_ecef.components if isinstance(g_cov_ecef, CovarianceSums)
              else lambda rows: [c[rows] for c in g_cov_ecef])

    def block(lo):
        s = slice(lo, lo + GEOMETRY_BLOCK)
        _geometry_block(network, g_fid[s], g_radar[s], (gx[s], gy[s], gz[s]), cov_of(s),
                        [c[s] for c in site_rel], frame_rows, {k: v[s] for k, v in out.items()})
    starts = range(0, n_groups, GEOMETRY_BLOCK)
    if len(starts) < 2:
        list(map(block, starts))
    else:
        # Disjoint blocks on the second core too (numpy releases the GIL in its loops).
        with ThreadPoolExecutor(max_workers=COMPUTE_THREADS, thread_name_prefix="radalign-lines") as pool:
            list(pool.map(block, starts))
    return Groups(fid=g_fid, radar=g_radar, n=g_n, ecef=g_ecef, **out)


def _geometry_block(network: Network, fid, radar, rows, cov6, site_rel, frame_rows, out: dict) -> None:
    """:func:`group_geometry` of one block of groups, written into ``out``'s views of its arrays."""
    ex, ey, ez, nx, ny, nz, fx, fy, fz = (c[fid] for c in frame_rows)
    gx, gy, gz = rows
    rx, ry, rz = gx - fx, gy - fy, gz - fz
    en = out["en"]
    en[:, 0] = ex * rx + ey * ry + ez * rz
    en[:, 1] = nx * rx + ny * ry + nz * rz
    cxx, cyy, czz, cxy, cxz, cyz = cov6
    # The covariance times the east and north rows, then dotted with them.
    ce = (cxx * ex + cxy * ey + cxz * ez, cxy * ex + cyy * ey + cyz * ez, cxz * ex + cyz * ey + czz * ez)
    cn = (cxx * nx + cxy * ny + cxz * nz, cxy * nx + cyy * ny + cyz * nz, cxz * nx + cyz * ny + czz * nz)
    s_ee = ex * ce[0] + ey * ce[1] + ez * ce[2]
    s_en = ex * cn[0] + ey * cn[1] + ez * cn[2]
    s_nn = nx * cn[0] + ny * cn[1] + nz * cn[2]
    cov = out["cov"]
    cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1] = s_ee, s_en, s_en, s_nn
    out["own_var"][:], out["own_normal"][:] = _own_line(s_ee, s_en, s_nn)
    # The radial direction in the fragment's frame: the site-relative centroid
    # projected on its east and north (the site's own offset from the frame cancels).
    dx, dy, dz = site_rel
    re = ex * dx + ey * dy + ez * dz
    rn = nx * dx + ny * dy + nz * dz
    scale = np.maximum(np.hypot(re, rn), 1.0)
    radial = out["radial"]
    radial[:, 0], radial[:, 1] = re / scale, rn / scale
    polar = out["polar"]
    polar[:, 0], polar[:, 1], polar[:, 2] = polar_of(network, radar, None, rows=rows, site_rel=site_rel)


def own_line(cov):
    """A radar's own line in a fragment, from its (G, 2, 2) east-north covariance.

    Returns the variance about the line (smallest eigenvalue, m^2) and the
    line's (east, north) unit normal (its eigenvector).
    """
    return _own_line(cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1])


def _own_line(a, b, c):
    """:func:`own_line` from the covariance's (G,) components ee, en, nn (contiguous: faster than the stack's)."""
    half_tr = 0.5 * (a + c)
    rad = np.sqrt(np.maximum(0.25 * (a - c) ** 2 + b * b, 0.0))
    theta = 0.5 * np.arctan2(2.0 * b, a - c)               # major axis angle from east
    s, co = geodesy.sin_cos(theta)                         # numpy's sin and cos are not vectorised
    return np.maximum(half_tr - rad, 0.0), np.stack([-s, co], -1)


def polar_of(network: Network, idx, ecef, rows=None, site_rel=None):
    """(range_m, azimuth_deg, h_m) of ECEF points as seen by radars ``idx``.

    ``rows``: :func:`_rows` of ``ecef``, and ``site_rel``: the points minus the
    radars' sites (three (G,) rows, ECEF m), when the caller has them.
    """
    x, y, z = _rows(ecef) if rows is None else rows
    if site_rel is None:
        ox, oy, oz = _rows(network.frames.ecef, idx)
        site_rel = (x - ox, y - oy, z - oz)
    dx, dy, dz = site_rel
    ex, ey, ez = _rows(network.frames.east, idx)
    nx, ny, nz = _rows(network.frames.north, idx)
    de = dx * ex + dy * ey + dz * ez
    dn = dx * nx + dy * ny + dz * nz
    rng = np.sqrt(dx * dx + dy * dy + dz * dz)
    az = np.mod(np.degrees(np.arctan2(de, dn)), 360.0)
    h = geodesy.ellipsoid_height(x, y, z)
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


def cross_track(groups: Groups, lines: Lines, noise_model: noise.NoiseModel, projected=None, scales=None):
    """Per group: cross-track coordinate y = <c, n> (m), its standard deviation (m), along-track variance (m^2).

    ``projected``: the noise model's ground projection at the centroids
    (:meth:`noise.NoiseModel.projection_of`), and ``scales`` its
    :meth:`noise.NoiseModel.ground_scales` there, when the caller has them.

    The variance of y is the centroid's noise across the line plus the
    heading's uncertainty times the centroid's along-track distance from the
    pooled centre.
    """
    fid, w, wsum = groups.fid, lines.weight, lines.weight_sum
    n_frag = len(wsum)
    # d = (sin A, cos A) and n = (-cos A, sin A) in (east, north): two gathers make both,
    # as contiguous (G,) rows (a gather of (G, 2) rows and strided columns cost several times that).
    ds, dc = (c[fid] for c in _rows(lines.direction_en))
    e, n = _rows(groups.en)
    slant = groups.polar[:, 0]
    g_y = e * -dc + n * ds
    height = groups.polar[:, 2]          # projects the noise at elevation (noise.NoiseModel)
    if scales is None:
        if projected is None:
            projected = noise_model.projection_of(groups.radar, slant, height)
        scales = noise_model.ground_scales(groups.radar, projected)
    var_cross = noise_model.variance_along(groups.radar, (-dc, ds), groups.radial, slant, scales=scales)
    var_along = noise_model.variance_along(groups.radar, (ds, dc), groups.radial, slant, scales=scales)
    c_east = np.bincount(fid, weights=w * e, minlength=n_frag) / wsum
    c_north = np.bincount(fid, weights=w * n, minlength=n_frag) / wsum
    along = (e - c_east[fid]) * ds + (n - c_north[fid]) * dc
    var_perp_f = np.bincount(fid, weights=w * var_cross, minlength=n_frag) / wsum
    var_heading = var_perp_f / (wsum * np.maximum(lines.var_along, 1.0))
    g_sigma_y = np.sqrt(var_cross / np.maximum(groups.n, 1) + along ** 2 * var_heading[fid])
    return g_y, g_sigma_y, var_along
