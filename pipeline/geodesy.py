"""WGS84 geometry, vectorised over numpy arrays.

Frames and units used throughout radalign:

* geodetic: ``lat_deg``, ``lon_deg`` (WGS84), ``h_m`` height above the ellipsoid;
* ECEF: ``x_m, y_m, z_m`` Earth-centred Earth-fixed (WGS84);
* ENU: east, north, up metres in the tangent plane at a reference point;
* radar polar: ``range_m`` slant range from the antenna, ``azimuth_deg`` clockwise
  from true north in the antenna's local tangent plane, and the target's
  ellipsoidal height ``alt_m`` (a radar measures no elevation: it is solved from
  the height, exactly, on the ellipsoid).

Every function broadcasts its arguments, so a site may be a scalar or one value
per plot.  No flat-Earth or single-radius-sphere shortcut is taken anywhere: at
400 km the Earth's curvature differs with azimuth by enough to move a plot tens
of metres.
"""
from __future__ import annotations

import numpy as np

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)            # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)         # second eccentricity squared

_DEG = np.pi / 180.0


def geodetic_to_ecef(lat_deg, lon_deg, h_m):
    """Geodetic (deg, deg, m above ellipsoid) -> ECEF metres, exact."""
    lat = np.asarray(lat_deg, dtype=float) * _DEG
    lon = np.asarray(lon_deg, dtype=float) * _DEG
    h = np.asarray(h_m, dtype=float)
    slat, clat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    x = (n + h) * clat * np.cos(lon)
    y = (n + h) * clat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * slat
    return x, y, z


def ecef_to_geodetic(x_m, y_m, z_m):
    """ECEF metres -> geodetic (lat_deg, lon_deg, h_m).

    Bowring's parametric-latitude start followed by two Newton refinements of
    the latitude; exact to well below a micrometre in height and 1e-12 deg for
    any point between the Earth's centre region and GEO (far beyond aircraft).
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    # Bowring (1976) start: already accurate to ~1e-9 rad near the surface.
    beta = np.arctan2(WGS84_A_M * z, WGS84_B_M * p)
    sb, cb = np.sin(beta), np.cos(beta)
    lat = np.arctan2(z + WGS84_EP2 * WGS84_B_M * sb ** 3,
                     p - WGS84_E2 * WGS84_A_M * cb ** 3)
    for _ in range(2):
        # One more Bowring step from the current latitude (fixed-point on beta).
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + WGS84_EP2 * WGS84_B_M * sb ** 3,
                         p - WGS84_E2 * WGS84_A_M * cb ** 3)
    slat, clat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    # Height along the normal; this form stays exact at the poles and equator.
    h = p * clat + z * slat - WGS84_A_M * WGS84_A_M / n
    return lat / _DEG, lon / _DEG, h


def geodetic_frame(x_m, y_m, z_m):
    """(lat_deg, lon_deg, h_m, basis) of ECEF points (N,): :func:`ecef_to_geodetic` and :func:`enu_basis` at once.

    ``basis`` (N, 3, 3): rows east, north, up (ECEF unit vectors).  The same
    Bowring start and two refinements as :func:`ecef_to_geodetic`, carried
    as (sine, cosine) pairs of the parametric and geodetic latitudes (no
    trigonometric function but the two arctangents of the angles returned):
    numpy's sin and cos are not vectorised, and the frame needs only them.
    """
    x, y, z = (np.asarray(v, dtype=float) for v in (x_m, y_m, z_m))
    p = np.hypot(x, y)
    tb_num, tb_den = WGS84_A_M * z, WGS84_B_M * p          # tan(beta) as a fraction
    for _ in range(3):
        inv = 1.0 / np.hypot(tb_num, tb_den)
        sb, cb = tb_num * inv, tb_den * inv
        num = z + WGS84_EP2 * WGS84_B_M * sb * sb * sb
        den = p - WGS84_E2 * WGS84_A_M * cb * cb * cb
        # tan(beta) = (1 - f) tan(lat)
        tb_num, tb_den = (1.0 - WGS84_F) * num, den
    inv = 1.0 / np.hypot(num, den)
    slat, clat = num * inv, den * inv
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * slat * slat)
    h = p * clat + z * slat - WGS84_A_M * WGS84_A_M / n
    safe_p = np.where(p > 0.0, p, 1.0)
    slon, clon = np.where(p > 0.0, y / safe_p, 0.0), np.where(p > 0.0, x / safe_p, 1.0)
    basis = np.empty(x.shape + (3, 3))
    basis[..., 0, 0], basis[..., 0, 1], basis[..., 0, 2] = -slon, clon, 0.0
    basis[..., 1, 0], basis[..., 1, 1], basis[..., 1, 2] = -slat * clon, -slat * slon, clat
    basis[..., 2, 0], basis[..., 2, 1], basis[..., 2, 2] = clat * clon, clat * slon, slat
    return np.degrees(np.arctan2(num, den)), np.degrees(np.arctan2(y, x)), h, basis


def enu_basis(lat_deg, lon_deg):
    """Unit vectors (east, north, up) in ECEF at the given geodetic point.

    Returns three arrays of shape ``(..., 3)``.
    """
    lat = np.asarray(lat_deg, dtype=float) * _DEG
    lon = np.asarray(lon_deg, dtype=float) * _DEG
    slat, clat = np.sin(lat), np.cos(lat)
    slon, clon = np.sin(lon), np.cos(lon)
    zero = np.zeros_like(slat * slon)
    east = np.stack([-slon + zero, clon + zero, zero], axis=-1)
    north = np.stack([-slat * clon, -slat * slon, clat + zero], axis=-1)
    up = np.stack([clat * clon, clat * slon, slat + zero], axis=-1)
    return east, north, up


def ecef_to_enu(x_m, y_m, z_m, lat0_deg, lon0_deg, h0_m):
    """ECEF metres -> ENU metres at the reference point (lat0, lon0, h0)."""
    x0, y0, z0 = geodetic_to_ecef(lat0_deg, lon0_deg, h0_m)
    dx = np.asarray(x_m, dtype=float) - x0
    dy = np.asarray(y_m, dtype=float) - y0
    dz = np.asarray(z_m, dtype=float) - z0
    e, n, u = enu_basis(lat0_deg, lon0_deg)
    east = e[..., 0] * dx + e[..., 1] * dy + e[..., 2] * dz
    north = n[..., 0] * dx + n[..., 1] * dy + n[..., 2] * dz
    up = u[..., 0] * dx + u[..., 1] * dy + u[..., 2] * dz
    return east, north, up


def enu_to_ecef(east_m, north_m, up_m, lat0_deg, lon0_deg, h0_m):
    """ENU metres at (lat0, lon0, h0) -> ECEF metres."""
    x0, y0, z0 = geodetic_to_ecef(lat0_deg, lon0_deg, h0_m)
    e, n, u = enu_basis(lat0_deg, lon0_deg)
    east = np.asarray(east_m, dtype=float)
    north = np.asarray(north_m, dtype=float)
    up = np.asarray(up_m, dtype=float)
    x = x0 + e[..., 0] * east + n[..., 0] * north + u[..., 0] * up
    y = y0 + e[..., 1] * east + n[..., 1] * north + u[..., 1] * up
    z = z0 + e[..., 2] * east + n[..., 2] * north + u[..., 2] * up
    return x, y, z


def ellipsoid_height(x_m, y_m, z_m):
    """Ellipsoidal height (m) of ECEF points, without trigonometric functions.

    One Bowring step from the parametric latitude, done algebraically; for
    points within 50 km of the surface its error is far below a micrometre
    (checked against :func:`ecef_to_geodetic` in the tests).  Used in the hot
    loop that solves a plot's elevation, so it works in place on a few
    buffers (fresh temporaries per operation cost more than the arithmetic).
    """
    x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x_m, y_m, z_m)))
    shape = x.shape
    x, y, z = (np.atleast_1d(v) for v in (x, y, z))
    # With t = tan(beta), q = cos(beta) = 1 / sqrt(1 + t^2) and (num, den) the
    # geodetic latitude's (sine, cosine) times L = hypot(num, den):
    # h = p cos + z sin - a sqrt(1 - e^2 sin^2)
    #   = (p den + z num - a sqrt(den^2 + (1 - e^2) num^2)) / L.
    p = x * x
    tmp = y * y
    p += tmp
    np.sqrt(p, out=p)
    t = np.divide(z, p)
    t *= WGS84_A_M / WGS84_B_M                     # tan of the parametric latitude
    t2 = np.multiply(t, t, out=tmp)
    q3 = t2 + 1.0
    np.sqrt(q3, out=q3)
    np.divide(1.0, q3, out=q3)                     # cos(beta)
    num = np.multiply(q3, q3)
    q3 *= num                                      # cos^3(beta)
    t *= t2
    t *= q3                                        # sin^3(beta)
    num = np.multiply(t, WGS84_EP2 * WGS84_B_M, out=num)
    num += z
    den = np.multiply(q3, -WGS84_E2 * WGS84_A_M, out=q3)
    den += p
    h = np.multiply(p, den, out=p)
    np.multiply(z, num, out=t)
    h += t
    num2 = np.multiply(num, num, out=num)
    den2 = np.multiply(den, den, out=den)
    np.multiply(num2, 1.0 - WGS84_E2, out=t)
    t += den2
    np.sqrt(t, out=t)
    t *= WGS84_A_M
    h -= t
    num2 += den2
    np.sqrt(num2, out=num2)                        # L
    h /= num2
    return h.reshape(shape)[()]


def sin_cos(angle_rad):
    """(sin, cos) of angles (rad) from one tangent of the half angle.

    numpy's float64 tan is vectorised where its sin and cos are not (here
    about 10x faster than the pair); the results are within a few 1e-16 of
    them (checked in the tests), metres x 1e-16 at radar ranges.
    """
    t = np.tan(0.5 * angle_rad)
    t2 = t * t
    inv = 1.0 + t2
    np.divide(1.0, inv, out=inv)
    t *= 2.0
    t *= inv                                       # sin = 2t / (1 + t^2)
    np.subtract(1.0, t2, out=t2)
    t2 *= inv                                      # cos = (1 - t^2) / (1 + t^2)
    return t, t2


class SiteFrames:
    """Per-radar constants for fast polar -> ECEF of many plots of few radars.

    ``SiteFrames(lat_deg, lon_deg, h_m)`` takes one value per radar;
    :meth:`polar_to_ecef` then takes a radar index per plot.
    """

    def __init__(self, lat_deg, lon_deg, h_m):
        self.lat_deg = np.atleast_1d(np.asarray(lat_deg, dtype=float))
        self.lon_deg = np.atleast_1d(np.asarray(lon_deg, dtype=float))
        self.h_m = np.atleast_1d(np.asarray(h_m, dtype=float))
        self.ecef = np.stack(geodetic_to_ecef(self.lat_deg, self.lon_deg, self.h_m), axis=-1)
        self.east, self.north, self.up = enu_basis(self.lat_deg, self.lon_deg)
        slat = np.sin(self.lat_deg * _DEG)
        w2 = 1.0 - WGS84_E2 * slat * slat
        self.inv_n = np.sqrt(w2) / WGS84_A_M                               # 1 / prime vertical radius
        self.inv_m = (w2 * np.sqrt(w2)) / (WGS84_A_M * (1.0 - WGS84_E2))   # 1 / meridian radius

    def polar_to_ecef(self, idx, range_m, azimuth_deg, alt_m, iterations: int = 2, *,
                      relative: bool = False, sin_el_offset=None, offset_out=None):
        """ECEF (x, y, z) of plots of radars ``idx`` (see :func:`polar_to_ecef`).

        Each Newton iteration multiplies the height error by about 1e-3: one
        leaves a few micrometres, two leave nanometres.  ``relative``: return
        ECEF components relative to each plot's own radar site (smaller
        numbers for sums; add ``self.ecef[idx]`` for absolute ECEF).  A caller
        that places the same plots many times (a solver's iterations) sorts
        them once by :meth:`site_order` and passes them sorted.
        ``sin_el_offset``, ``offset_out`` (arrays like ``range_m``, 1-D): as
        :meth:`solve_trig`'s, per plot (a warm start from a placement of the
        same plots nearby, and what this one's steps end with).
        """
        idx = np.asarray(idx)
        r = np.asarray(range_m, dtype=float)
        az = np.asarray(azimuth_deg, dtype=float)
        h = np.asarray(alt_m, dtype=float)
        n_sites = len(self.h_m)
        offsets = (sin_el_offset, offset_out)
        if n_sites <= 64 and r.size > 8 * n_sites and idx.ndim == 1:
            # Many plots of few radars: per radar, with the site's constants as scalars.
            if idx.size and not np.all(idx[1:] >= idx[:-1]):
                order = self.site_order(idx)
                sorted_out = None if offset_out is None else np.empty(r.shape)
                parts = self._per_site(idx[order], r[order], az[order], h[order], iterations, relative,
                                       (None if sin_el_offset is None else sin_el_offset[order], sorted_out))
                out = tuple(np.empty(r.shape) for _ in range(3))
                for o, p in zip(out, parts):
                    o[order] = p
                if offset_out is not None:
                    offset_out[order] = sorted_out
                return out
            return self._per_site(idx, r, az, h, iterations, relative, offsets)
        return self._solve(idx, r, az, h, iterations, relative, offsets)

    @staticmethod
    def site_order(idx) -> np.ndarray:
        """The stable sort of plots by radar index ``idx`` that :meth:`polar_to_ecef` makes."""
        # One stable sort (radix, on small integers) instead of a pass over idx per radar.
        idx = np.asarray(idx)
        return np.argsort(idx.astype(np.int8 if len(idx) == 0 or idx.max() < 127 else np.int64), kind="stable")

    def _per_site(self, idx, r, az, h, iterations, relative, offsets=(None, None)):
        """polar_to_ecef of plots sorted by site: each site's run of plots as one slice."""
        bounds = np.searchsorted(idx, np.arange(len(self.h_m) + 1))
        if bounds[0] == 0 and bounds[-1] == idx.size and np.count_nonzero(np.diff(bounds)) == 1:
            return self._solve(int(idx[0]), r, az, h, iterations, relative, offsets)
        px, py, pz = (np.empty(r.shape) for _ in range(3))
        for k in np.flatnonzero(np.diff(bounds)):
            s = slice(bounds[k], bounds[k + 1])
            px[s], py[s], pz[s] = self._solve(int(k), r[s], az[s], h[s], iterations, relative,
                                              tuple(None if o is None else o[s] for o in offsets))
        return px, py, pz

    def _solve(self, k, r, az_deg, h, iterations, relative=False, offsets=(None, None)):
        """Elevation solve for plots of site(s) ``k`` (an index array, or one site as an int);
        ``offsets``: :meth:`solve_trig`'s (sin_el_offset, offset_out)."""
        r, az_deg, h = np.broadcast_arrays(r, az_deg, h)
        shape = r.shape
        r, az_deg, h = (np.atleast_1d(v) for v in (r, az_deg, h))
        saz, caz = sin_cos(az_deg * _DEG)
        xyz = self.solve_trig(k, r, saz, caz, self.euler_radius_m(k, saz, caz), h, iterations, relative,
                              sin_el_offset=offsets[0], offset_out=offsets[1])
        return tuple(v.reshape(shape)[()] for v in xyz)

    def euler_radius_m(self, k, sin_az, cos_az):
        """Euler radius of curvature (m) of the ellipsoid at sites ``k`` in azimuths of these sine and cosine."""
        rt = np.multiply(cos_az, cos_az)
        rt *= self.inv_m[k]
        tmp = np.multiply(sin_az, sin_az)
        tmp *= self.inv_n[k]
        rt += tmp
        return np.divide(1.0, rt, out=rt)

    def solve_trig(self, k, r, sin_az, cos_az, radius_m, h, iterations, relative=False, *,
                   sin_el_offset=None, offset_out=None, out=None):
        """:meth:`polar_to_ecef` of plots of site(s) ``k`` given the sine and cosine of their azimuths.

        ``radius_m``: :meth:`euler_radius_m` of them (the caller may share it
        with the refraction chord).  The elevation starts on that sphere;
        ``iterations`` Newton steps on the exact height follow.
        ``offset_out`` (array like ``r``): receives what the steps added to the
        sphere's sine of elevation (and ``sin_el_offset``, when given).  ``sin_el_offset``: such an offset, from a
        solve of the same plots with nearly the same range and azimuth, added
        to the sphere's start (then ``iterations`` is usually 0: the offset
        changes with range and azimuth far more slowly than it is large).
        ``out`` ((3, N) array, with ``relative``): where the components are written.

        In place on a few buffers: per plot it is some sixty arithmetic
        operations, and a fresh temporary for each would cost more than they do.
        """
        r, saz, caz, h, radius = np.broadcast_arrays(r, sin_az, cos_az, h, radius_m)
        shape = r.shape
        r, saz, caz, h, radius = (np.atleast_1d(v) for v in (r, saz, caz, h, radius))
        e, n, u, o = self.east[k], self.north[k], self.up[k], self.ecef[k]
        ex, ey, ez = e[..., 0], e[..., 1], e[..., 2]
        nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
        ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
        ox, oy, oz = o[..., 0], o[..., 1], o[..., 2]
        h0 = self.h_m[k]
        tmp = np.empty(r.shape)
        rs = radius + h0
        rt = radius + h
        inv_2rrs = 2.0 * r
        inv_2rrs *= rs
        np.divide(1.0, inv_2rrs, out=inv_2rrs)
        sin_el = np.multiply(rt, rt)
        np.multiply(rs, rs, out=tmp)
        sin_el -= tmp
        np.multiply(r, r, out=tmp)
        sin_el -= tmp
        sin_el *= inv_2rrs
        np.clip(sin_el, -1.0, 1.0, out=sin_el)
        if sin_el_offset is not None:
            sin_el += sin_el_offset
        if offset_out is not None:
            # From the given offset (``offset_out`` may be that array: then it is only added to).
            offset_out[...] = 0.0 if sin_el_offset is None else sin_el_offset
        # Horizontal unit direction of the ray, in ECEF (the range comes with the
        # elevation's cosine).  East has no z component: that product is skipped.
        hv = []
        for ec, nc in ((ex, nx), (ey, ny), (ez, nz)):
            hc = np.multiply(caz, nc)
            if np.any(ec != 0.0):
                np.multiply(saz, ec, out=tmp)
                hc += tmp
            hv.append(hc)
        if iterations:
            gain = np.multiply(2.0, rt, out=rt)
            gain *= inv_2rrs
        c_el, rs_el = rs, inv_2rrs                 # their buffers, free from here
        d = [np.empty(r.shape) for _ in range(3)] if out is None or not relative else list(out)
        for it in range(iterations + 1):
            np.multiply(sin_el, sin_el, out=c_el)
            np.subtract(1.0, c_el, out=c_el)
            np.maximum(0.0, c_el, out=c_el)
            np.sqrt(c_el, out=c_el)
            c_el *= r                              # r cos(el)
            np.multiply(r, sin_el, out=rs_el)
            for dc, hc, uc in zip(d, hv, (ux, uy, uz)):
                np.multiply(c_el, hc, out=dc)
                np.multiply(rs_el, uc, out=tmp)
                dc += tmp
            if it == iterations:
                break
            # Newton on the exact height; the Euler-sphere start is within metres.
            step = ellipsoid_height(ox + d[0], oy + d[1], oz + d[2])
            step -= h
            step *= gain
            sin_el -= step
            if offset_out is not None:
                offset_out -= step.reshape(offset_out.shape)
        if relative:
            px, py, pz = d
        else:
            px, py, pz = ox + d[0], oy + d[1], oz + d[2]
        bad = np.abs(h - h0) > r
        if np.any(bad):
            for v in (px, py, pz):                 # buffers of this call (or ``out``): NaN in place
                v[bad] = np.nan
        return px.reshape(shape)[()], py.reshape(shape)[()], pz.reshape(shape)[()]


def polar_to_ecef(site_lat_deg, site_lon_deg, site_h_m, range_m, azimuth_deg, alt_m):
    """Radar polar (slant range, azimuth, target height) -> ECEF metres.

    The elevation angle is the unknown: it is solved so that the point at
    ``range_m`` along the ray has ellipsoidal height ``alt_m``.  Start from the
    sphere of the Euler radius of curvature in the plot's azimuth, then Newton
    on the exact ellipsoidal height.  Where no elevation reaches the height
    (range shorter than the height difference) the result is NaN.
    """
    lat0, lon0, h0, r, az, h = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (site_lat_deg, site_lon_deg, site_h_m,
                                                range_m, azimuth_deg, alt_m)))
    shape = r.shape
    frames = SiteFrames(lat0.ravel(), lon0.ravel(), h0.ravel())
    idx = np.arange(r.size)
    x, y, z = frames.polar_to_ecef(idx, r.ravel(), az.ravel(), h.ravel())
    return x.reshape(shape), y.reshape(shape), z.reshape(shape)


def polar_to_geodetic(site_lat_deg, site_lon_deg, site_h_m, range_m, azimuth_deg, alt_m):
    """Radar polar -> geodetic (lat_deg, lon_deg, h_m); see :func:`polar_to_ecef`."""
    x, y, z = polar_to_ecef(site_lat_deg, site_lon_deg, site_h_m, range_m, azimuth_deg, alt_m)
    return ecef_to_geodetic(x, y, z)


def ecef_to_polar(site_lat_deg, site_lon_deg, site_h_m, x_m, y_m, z_m):
    """ECEF metres -> radar polar (range_m, azimuth_deg in [0, 360), elevation_deg)."""
    east, north, up = ecef_to_enu(x_m, y_m, z_m, site_lat_deg, site_lon_deg, site_h_m)
    rng = np.sqrt(east * east + north * north + up * up)
    az = np.mod(np.arctan2(east, north) / _DEG, 360.0)
    az = np.where(az >= 360.0, 0.0, az)
    el = np.arctan2(up, np.hypot(east, north)) / _DEG
    return rng, az, el


def geodetic_to_polar(site_lat_deg, site_lon_deg, site_h_m, lat_deg, lon_deg, h_m):
    """Geodetic -> radar polar (range_m, azimuth_deg, elevation_deg)."""
    x, y, z = geodetic_to_ecef(lat_deg, lon_deg, h_m)
    return ecef_to_polar(site_lat_deg, site_lon_deg, site_h_m, x, y, z)
