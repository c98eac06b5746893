"""Tropospheric range excess: measured slant range against the straight chord.

A radar measures the electrical path length c * t / 2.  By Fermat's principle the
optical path along the bent ray equals that along the straight chord to first
order in the bending, so

    slant = chord + 1e-6 * integral over the chord of N(z) ds,
    N(z) = N0 * exp(-z / H)       (refractivity, N-units; z height above the ellipsoid)

(ITU-R P.453: the exponential reference atmosphere, N0 = 315, H = 7.35 km; the
second-order geometric term of the bending is below 2 m even at 300 km grazing,
and not modelled).  Units: metres; refractivity in N-units (1e-6).

Geometry (WGS84): the heights along the chord are those above the sphere of the
Euler radius of curvature R of the ellipsoid at the site in the plot's azimuth,
through the site's and the target's exact ellipsoidal heights.  With a = R + h0,
b = R + h1 and chord r, the point at fraction u of the chord is at distance

    |P(u)|^2 = (1-u) a^2 + u b^2 - u (1-u) r^2

from the sphere's centre (exact for the sphere), so z(u) = |P(u)| - R; the
integral is Gauss-Legendre in u (six nodes).  Tests check it against the exact
WGS84 heights of points along the chord.

The inverse (a plot's chord from its measured slant range, once per plot on
every alignment pass) is one Newton step with the excess's slope from the same
nodes: six exponentials per plot, where the first fixed point took twelve.
The first forms stay here, private, as the tests' reference.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import geodesy

N0_DEFAULT = 315.0                  # N-units, ITU-R P.453 mean surface refractivity
SCALE_HEIGHT_DEFAULT_M = 7350.0
GAUSS_NODES = 6                     # 3e-7 m from the converged integral (checked: 8, 12, 16 nodes)
_U, _W = np.polynomial.legendre.leggauss(GAUSS_NODES)
_U, _W = 0.5 * (_U + 1.0), 0.5 * _W  # on [0, 1]
# Five nodes are 1.3 mm off six at a 450 km grazing chord: six stay.


def euler_radius_m(lat_deg, azimuth_deg):
    """Radius of curvature (m) of the WGS84 ellipsoid at ``lat_deg`` in ``azimuth_deg`` (Euler)."""
    s = np.sin(np.radians(lat_deg))
    w2 = 1.0 - geodesy.WGS84_E2 * s * s
    n = geodesy.WGS84_A_M / np.sqrt(w2)
    m = geodesy.WGS84_A_M * (1.0 - geodesy.WGS84_E2) / (w2 * np.sqrt(w2))
    a = np.radians(azimuth_deg)
    return 1.0 / (np.cos(a) ** 2 / m + np.sin(a) ** 2 / n)


def slant_excess_m(chord_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                   scale_height_m=SCALE_HEIGHT_DEFAULT_M):
    """Range excess (m) of the slant range over the straight chord (m) between the heights."""
    return _excess_m(chord_m, site_h_m, target_h_m, radius_m, n0, scale_height_m, slope=False)[0]


def chord_from_slant_m(slant_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                       scale_height_m=SCALE_HEIGHT_DEFAULT_M, newton_steps: int = 1):
    """Straight chord (m) whose slant range (m) was measured: solves chord + excess = slant.

    Newton with the excess's exact slope (from the same nodes), from the
    chord whose excess is that of a uniform atmosphere at the height of the
    chord's midpoint (the mean of the ends' heights less the sag r^2 / 8R):
    that start is within ~100 m, and one step then leaves < 1e-4 m over the
    inputs' whole range (0.5-450 km, -500 m to 15 km, N0 to 450, H 5-10 km;
    swept by the tests against the reference fixed point).
    """
    slant = np.asarray(slant_m, dtype=float)
    h0, h1 = np.asarray(site_h_m, dtype=float), np.asarray(target_h_m, dtype=float)
    chord = _uniform_start(slant, h0, h1, radius_m, n0, scale_height_m)
    return _newton_chord(slant, h0, h1, radius_m, n0, scale_height_m, newton_steps, chord)[0]


def chord_and_slope_m(slant_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                      scale_height_m=SCALE_HEIGHT_DEFAULT_M):
    """(:func:`chord_from_slant_m`, d excess / d chord of the Newton step): the chord and the excess's slope.

    The excess is N0 times a function of the chord and the heights, so both
    scale with N0; a later slant s' of the same plot under N0' has the chord
    c + (s' - c - E N0'/N0) / (1 + slope N0'/N0) (E = s - c, its excess),
    off by half the excess's curvature (< 1e-8 per m) times the chord's move squared.
    """
    slant = np.asarray(slant_m, dtype=float)
    h0, h1 = np.asarray(site_h_m, dtype=float), np.asarray(target_h_m, dtype=float)
    chord = _uniform_start(slant, h0, h1, radius_m, n0, scale_height_m)
    return _newton_chord(slant, h0, h1, radius_m, n0, scale_height_m, 1, chord)


def _uniform_start(slant, h0, h1, radius_m, n0, scale_height_m):
    """The chord whose excess is a uniform atmosphere's at the chord's mid-height (within ~100 m)."""
    k = 1e-6 * np.asarray(n0, dtype=float)
    z_mid = slant * slant
    z_mid /= -8.0 * np.asarray(radius_m, dtype=float)
    z_mid += 0.5 * (h0 + h1)
    z_mid *= -1.0 / scale_height_m
    chord = np.exp(z_mid, out=z_mid)
    chord *= k
    chord += 1.0
    return np.divide(slant, chord, out=chord)


def _newton_chord(slant, h0, h1, radius_m, n0, scale_height_m, newton_steps, chord):
    """(chord, slope): ``newton_steps`` Newton steps on chord + excess = slant from ``chord``; the last one's slope."""
    slope = None
    for _ in range(newton_steps):
        excess, slope = _excess_m(chord, h0, h1, radius_m, n0, scale_height_m, slope=True)
        excess -= slant
        excess += chord                       # chord + excess - slant
        excess /= slope + 1.0
        chord = chord - excess
    return chord, slope


def _excess_m(chord_m, site_h_m, target_h_m, radius_m, n0, scale_height_m, slope: bool):
    """(excess (m), d excess / d chord or None): Gauss-Legendre over the chord, in place.

    Per node the squared distance from the sphere's centre is
    R^2 + d2(u) with d2 = A + u (D + u r^2), A = h0 (2R + h0), D = h1 (2R + h1)
    - A - r^2 (the exact |P(u)|^2 - R^2 of the module docstring, made once
    per plot and then two operations per node; no cancellation: each term is
    at most ~2e11 m^2 and z = d2 / (R + sqrt(R^2 + d2)) needs 1e-4 m^2).
    The slope: dz/dr = -u (1-u) r / (R + z), so
    d excess / dr = 1e-6 N0 (sum w e + r^2 / H sum w u (1-u) e / (R + z)),
    e = exp(-z / H).
    """
    r, radius, h0, h1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                              (chord_m, radius_m, site_h_m, target_h_m)))
    shape = r.shape
    r, radius, h0, h1 = (np.atleast_1d(v) for v in (r, radius, h0, h1))
    r2 = r * r
    two_r = radius + radius
    a = two_r + h0
    a *= h0
    d = two_r + h1
    d *= h1
    d -= a
    d -= r2
    ra = radius * radius
    ra += a
    minus_inv_h = -1.0 / scale_height_m
    integral = np.zeros(r.shape)
    moment = np.zeros(r.shape) if slope else None
    t, s, e = np.empty(r.shape), np.empty(r.shape), two_r   # two_r's buffer is free
    for u, w in zip(_U.tolist(), _W.tolist()):
        np.multiply(r2, u, out=t)
        t += d
        t *= u                                # d2 - A
        np.add(t, ra, out=s)
        np.sqrt(s, out=s)                     # R + z
        t += a                                # d2
        np.add(s, radius, out=e)
        np.divide(t, e, out=e)                # z
        e *= minus_inv_h
        np.exp(e, out=e)
        e *= w
        integral += e
        if slope:
            e *= u * (1.0 - u)
            e /= s
            moment += e
    k = 1e-6 * n0
    excess = np.multiply(r, integral)
    excess *= k
    if not slope:
        return excess.reshape(shape)[()], None
    moment *= r2
    moment *= -minus_inv_h
    moment += integral
    moment *= k
    return excess.reshape(shape)[()], moment.reshape(shape)[()]


@dataclass(frozen=True)
class Refraction:
    """The run's refractivity profile: surface ``n0`` (N-units), ``scale_height_m``."""

    n0: float = N0_DEFAULT
    scale_height_m: float = SCALE_HEIGHT_DEFAULT_M

    def chord_m(self, frames: geodesy.SiteFrames, idx, slant_m, azimuth_deg, target_h_m):
        """Chords of plots of radars ``idx`` (``frames``) from their bias-corrected slant ranges."""
        if self.n0 == 0.0:
            return np.asarray(slant_m, dtype=float)
        radius = _frames_radius(frames, idx, azimuth_deg)
        return chord_from_slant_m(slant_m, frames.h_m[idx], target_h_m, radius, self.n0,
                                  self.scale_height_m)

    def slant_m(self, frames: geodesy.SiteFrames, idx, chord_m, azimuth_deg, target_h_m):
        """Slant ranges the radars ``idx`` measure for true chords (the forward model)."""
        radius = _frames_radius(frames, idx, azimuth_deg)
        return np.asarray(chord_m, dtype=float) + slant_excess_m(
            chord_m, frames.h_m[idx], target_h_m, radius, self.n0, self.scale_height_m)


def _frames_radius(frames: geodesy.SiteFrames, idx, azimuth_deg):
    """Euler radius (m) in ``azimuth_deg`` at the sites ``idx``: 1/R = 1/N + cos^2(A) (1/M - 1/N).

    cos^2 = 1 / (1 + tan^2): numpy's float64 tan is vectorised, its sin and cos
    are not (six times the cost of the whole formula).
    """
    inv_n = frames.inv_n[idx]
    t = np.tan(np.radians(azimuth_deg))
    return 1.0 / (inv_n + (frames.inv_m[idx] - inv_n) / (1.0 + t * t))


# The reference the tests hold the fast forms to (within 1 mm over the inputs' whole range).

def _reference_slant_excess_m(chord_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                              scale_height_m=SCALE_HEIGHT_DEFAULT_M):
    """The six-node integral as first written (node by node, |P|^2 - R^2 per node): the tests' reference."""
    r, radius, h0, h1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                              (chord_m, radius_m, site_h_m, target_h_m)))
    # Per node |P|^2 - R^2 without cancellation: a^2 - R^2 = h0 (2R + h0).
    span0, span1 = 2.0 * radius + h0, 2.0 * radius + h1
    radius2 = radius * radius
    integral = np.zeros(r.shape)
    d2, tmp = np.empty(r.shape), np.empty(r.shape)
    for u, w in zip(_U.tolist(), _W.tolist()):
        np.multiply(1.0 - u, h0, out=d2)
        d2 *= span0
        np.multiply(u, h1, out=tmp)
        tmp *= span1
        d2 += tmp
        np.multiply(u * (1.0 - u), r, out=tmp)
        tmp *= r
        d2 -= tmp
        # z = d2 / (sqrt(R^2 + d2) + R), then exp(-z / H)
        np.add(radius2, d2, out=tmp)
        np.sqrt(tmp, out=tmp)
        tmp += radius
        np.divide(d2, tmp, out=d2)
        np.negative(d2, out=d2)
        d2 /= scale_height_m
        np.exp(d2, out=d2)
        d2 *= w
        integral += d2
    return 1e-6 * n0 * r * integral


def _reference_chord_from_slant_m(slant_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                                  scale_height_m=SCALE_HEIGHT_DEFAULT_M, iterations: int = 2):
    """The fixed point first used (the tests' reference): each iteration shrinks the error by
    d(excess)/d(chord) < N0 * 1e-6; two leave < 1e-5 m from 70 m of excess."""
    slant = np.asarray(slant_m, dtype=float)
    chord = slant
    for _ in range(iterations):
        chord = slant - _reference_slant_excess_m(chord, site_h_m, target_h_m, radius_m, n0, scale_height_m)
    return chord
