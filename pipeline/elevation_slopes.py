"""The slope of a plot's elevation solve in its azimuth (WGS84), for placing it again a step away.

:meth:`pipeline.geodesy.SiteFrames.solve_trig` starts each elevation on the
Euler sphere and a Newton step on the exact ellipsoidal height adds an
offset to its sine; a later solve of the same plot with a corrected azimuth
a step away starts from that offset moved by this slope.
"""
from __future__ import annotations

import numpy as np

from pipeline.geodesy import WGS84_E2, SiteFrames


def offset_slope(frames: SiteFrames, k, r, saz, caz, radius, h, sin_el, cos_el, d, offset, slope_out):
    """d offset / d azimuth (per rad) of the Newton offset, into ``slope_out`` (an array like ``r``).

    For plots of site(s) ``k`` of ``frames`` just solved by
    :meth:`pipeline.geodesy.SiteFrames.solve_trig` (``sin_el``, ``cos_el``
    and ``offset`` its results, ``radius`` the Euler radius (m), ``h`` the
    target heights (m), ``r`` the chords (m), ``d`` the solved components
    relative to the site, ECEF m).

    The solved sine S of the elevation puts the point P(S, azimuth, r) = o +
    r (cos_el hdir + S up) at height h: at height h over its foot point the
    height's gradient is along g = P + w z^, w = Pz N e^2 / (N (1 - e^2) + h),
    so dS/daz = -(g . dP/daz) / (g . dP/dS).  In the
    site's east, north, up (o . east = 0, east has no z): with
    A = o . north + w north_z, g . hdir = r cos_el + cos(az) A and g . dP/daz =
    -r cos_el sin(az) A (the ellipsoid's small departure from the sphere, free
    of cancellation).  The Euler sphere's S_s = (rt^2 - rs^2 - r^2) / (2 r rs)
    moves with the azimuth through the radius; the offset is S - S_s.  (In the
    range the offset grows as r^2: its slope is 2 offset / r, within 0.06 mm
    a 300 m step at 450 km; no array of its own.)
    """
    n_site = 1.0 / frames.inv_n[k]
    north, up, o = frames.north[k], frames.up[k], frames.ecef[k]
    tmp = np.add(o[..., 2], d[2])
    w = np.add(h, n_site * (1.0 - WGS84_E2))
    np.divide(n_site * WGS84_E2, w, out=w)
    w *= tmp                                           # (f - 1) Pz
    a = np.multiply(w, north[..., 2])
    a += np.sum(o * north, axis=-1)
    along = np.multiply(r, cos_el)                     # g . hdir
    np.multiply(caz, a, out=tmp)
    along += tmp
    gu = np.multiply(w, up[..., 2], out=w)             # g . up
    gu += np.sum(o * up, axis=-1)
    np.multiply(r, sin_el, out=tmp)
    gu += tmp
    den = np.multiply(cos_el, gu)                      # (g . dP/dS) cos_el / r
    np.multiply(sin_el, along, out=tmp)
    den -= tmp
    d_az = slope_out
    # dS/daz = cos_el^2 sin(az) A / den, less the sphere's dS_s/dR dR/daz.
    np.multiply(cos_el, cos_el, out=d_az)
    d_az *= saz
    d_az *= a
    d_az /= den
    sphere = np.subtract(sin_el, offset, out=a)        # S_s
    rs = radius + frames.h_m[k]
    ds_dradius = np.subtract(h, frames.h_m[k], out=tmp)
    ds_dradius /= r
    ds_dradius -= sphere
    ds_dradius /= rs
    ds_dradius *= frames.radius_per_azimuth_m(k, saz, caz, radius)
    d_az -= ds_dradius
