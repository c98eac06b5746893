"""The slopes of a plot's elevation solve in its azimuth and range (WGS84), for placing it again a step away.

:meth:`pipeline.geodesy.SiteFrames.solve_trig` starts each elevation on the
Euler sphere and a Newton step on the exact ellipsoidal height adds an
offset to its sine; a later solve of the same plot with a corrected azimuth
and range a step away starts from that offset moved by these slopes.
"""
from __future__ import annotations

import numpy as np

from pipeline.geodesy import WGS84_E2, SiteFrames


def offset_slopes(frames: SiteFrames, k, r, saz, caz, radius, h, sin_el, cos_el, d, offset, slopes_out):
    """d offset / d azimuth (per rad) and d offset / d range (per m) of the Newton offset, into ``slopes_out``.

    For plots of site(s) ``k`` of ``frames`` just solved by
    :meth:`pipeline.geodesy.SiteFrames.solve_trig` (``sin_el``, ``cos_el``
    and ``offset`` its results, ``radius`` the Euler radius (m), ``h`` the
    target heights (m), ``r`` the chords (m)).

    The solved sine S of the elevation puts the point X(S, azimuth, r) at
    height h: at a point of aircraft height the height's gradient is along
    g = (X, Y, Z (N + h) / (N (1 - e^2) + h)), so dS/dq = -(g . dX/dq) / (g . dX/dS) for
    q = azimuth, range; the Euler sphere's S_s = (rt^2 - rs^2 - r^2) / (2 r rs)
    moves with the range and, through the radius, with the azimuth; the
    offset is S - S_s.  ``d``: the solved components relative to the site.
    """
    o = frames.ecef[k]
    g = [np.add(o[..., i], d[i]) for i in range(3)]
    # At height h over the foot point, z (N + h) / (N (1 - e^2) + h) along the
    # normal: the component across the ray is the ellipsoid's small departure
    # from the sphere, so the direction must hold to 1e-8 (the site's N moves it 1e-9).
    n_site = 1.0 / frames.inv_n[k]
    tmp = np.add(n_site, h)
    g[2] *= tmp
    np.add(n_site * (1.0 - WGS84_E2), h, out=tmp)
    g[2] /= tmp

    def dot(basis):
        acc = np.multiply(g[0], basis[..., 0])
        for i in (1, 2):
            np.multiply(g[i], basis[..., i], out=tmp)
            acc += tmp
        return acc
    ge, gn, gu = dot(frames.east[k]), dot(frames.north[k]), dot(frames.up[k])
    along = np.multiply(saz, ge)                       # g . horizontal direction
    np.multiply(caz, gn, out=tmp)
    along += tmp
    across = np.multiply(caz, ge, out=ge)              # g . its azimuth derivative
    np.multiply(saz, gn, out=tmp)
    across -= tmp
    den = np.multiply(cos_el, gu, out=gn)              # (g . dX/dS) cos_el / r
    np.multiply(sin_el, along, out=tmp)
    den -= tmp
    d_az, d_r = slopes_out
    # dS/daz = -cos_el^2 across / den; the sphere's part: dS_s/dR dR/daz.
    np.multiply(cos_el, cos_el, out=d_az)
    d_az *= across
    d_az /= den
    np.negative(d_az, out=d_az)
    sphere = np.subtract(sin_el, offset, out=across)   # S_s
    rs = radius + frames.h_m[k]
    ds_dradius = np.subtract(h, frames.h_m[k], out=g[0])
    ds_dradius /= r
    ds_dradius -= sphere
    ds_dradius /= rs
    per_az = frames.radius_per_azimuth_m(k, saz, caz, radius)
    ds_dradius *= per_az
    d_az -= ds_dradius
    # dS/dr = -cos_el (cos_el along + sin_el gu) / (r den); dS_s/dr = -1/rs - S_s/r.
    np.multiply(cos_el, along, out=d_r)
    np.multiply(sin_el, gu, out=tmp)
    d_r += tmp
    d_r *= cos_el
    den *= r
    d_r /= den
    np.negative(d_r, out=d_r)
    np.divide(1.0, rs, out=rs)
    d_r += rs
    sphere /= r
    d_r += sphere

