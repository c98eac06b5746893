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
integral is Gauss-Legendre in u.  Tests check it against the exact WGS84
heights of points along the chord.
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
    r, radius, h0, h1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in
                                              (chord_m, radius_m, site_h_m, target_h_m)))
    # Node by node on arrays of the plots' shape (a (plots, nodes) array of
    # temporaries per operation costs 3x more in memory traffic); per node
    # the same operations as |P|^2 - R^2 without cancellation:
    # a^2 - R^2 = h0 (2R + h0).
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


def chord_from_slant_m(slant_m, site_h_m, target_h_m, radius_m, n0=N0_DEFAULT,
                       scale_height_m=SCALE_HEIGHT_DEFAULT_M, iterations: int = 2):
    """Straight chord (m) whose slant range (m) was measured: solves chord + excess = slant.

    Fixed point: d(excess)/d(chord) is below N0 * 1e-6 = 3e-4, so each iteration
    shrinks the error by that factor (two leave < 1e-5 m from 70 m of excess).
    """
    slant = np.asarray(slant_m, dtype=float)
    chord = slant
    for _ in range(iterations):
        chord = slant - slant_excess_m(chord, site_h_m, target_h_m, radius_m, n0, scale_height_m)
    return chord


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
    a = np.radians(azimuth_deg)
    ca, sa = np.cos(a), np.sin(a)
    return 1.0 / (ca * ca * frames.inv_m[idx] + sa * sa * frames.inv_n[idx])
