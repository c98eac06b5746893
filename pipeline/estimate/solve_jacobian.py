"""Analytic Jacobian of the solver's exact model (:func:`pipeline.estimate.solve_base.model`).

The model places each group's corrected polar point ``P(chord, az, h)`` on
WGS84 (:meth:`pipeline.geodesy.SiteFrames.polar_to_ecef`: the elevation is
solved so that the point at ``chord`` along the ray has ellipsoidal height
``h``) and projects it on the fragment normal ``n``: ``e = y + <P - P0, n>``.
Its derivatives follow from the point already placed, without placing it
again:

* the ray ``u = (P - O) / chord`` from the site ``O``, its elevation
  derivative ``T = chord du/del = chord (U - sin(el) u) / cos(el)`` and its
  azimuth derivative ``A = chord du/daz = chord cos(el) (cos az E - sin az N)``
  (site east, north, up ``E, N, U``; per radian);
* the constraint ``h(P) = h`` with ``grad h = nu`` (the unit ellipsoid normal
  at P) gives the elevation's change, so at fixed height
  ``dP/dchord = u - T <nu, u>/<nu, T>``, ``dP/daz = A - T <nu, A>/<nu, T>``
  and ``dP/dh = T / <nu, T>``;
* the chord solves ``chord + X(chord, h, R(az), N0) = slant``
  (:func:`pipeline.estimate.refraction.chord_from_slant_m`; ``X`` the
  tropospheric excess, ``R`` the Euler radius in the azimuth), so
  ``dchord = (dslant - X_h dh - X_R dR - X/N0 dN0) / (1 + X_chord)``.

Entry point: :func:`model_derivatives` (:func:`model_derivatives_stacked`: as columns, cache-sized
pieces at a time).  The forward differences of the
model (``solve_base.JACOBIAN = "differences"``) agree with these to their own
truncation error (checked in the tests).  Units: metres, degrees of azimuth,
N-units.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import geodesy
from pipeline.estimate import refraction as refr_mod

_DEG = np.pi / 180.0
# The excess's derivatives are corrections of a few 1e-4 (chord), 1e-2 (height) to
# the geometry's columns: four Gauss-Legendre nodes leave ~1e-6 of them, ~1e-8 of a
# column.  The excess itself (the refractivity's column) is the evaluation's own,
# slant minus chord.
DERIVATIVE_NODES = 4
_U3, _W3 = np.polynomial.legendre.leggauss(DERIVATIVE_NODES)
_U3, _W3 = 0.5 * (_U3 + 1.0), 0.5 * _W3


@dataclass
class PointState:
    """What one exact evaluation of a part of the model computed (arrays over its groups)."""

    p_ecef: np.ndarray            # (G, 3) the corrected point, ECEF m
    chord_m: np.ndarray           # (G,) the straight chord placed
    slant_m: np.ndarray           # (G,) the corrected slant range it came from
    h_m: np.ndarray               # (G,) the height the point was placed at
    az_deg: np.ndarray            # (G,) the corrected azimuth
    gain_denominator: np.ndarray  # (G,) 1 + range gain (current + increment)
    radius_m: np.ndarray | None   # (G,) Euler radius of the azimuth (None: no refraction)
    n0: float | None              # refractivity used (None: no refraction in the network)
    sin_cos_az: tuple | None = None   # (sin, cos) of az_deg by sin_cos_deg, when the radius was made from them

    def piece(self, rows: slice) -> PointState:
        """The state of the groups ``rows``."""
        return PointState(self.p_ecef[rows], self.chord_m[rows], self.slant_m[rows], self.h_m[rows],
                          self.az_deg[rows], self.gain_denominator[rows],
                          None if self.radius_m is None else self.radius_m[rows], self.n0,
                          None if self.sin_cos_az is None else tuple(v[rows] for v in self.sin_cos_az))


def ellipsoid_normal(x, y, z):
    """Unit normal (three (G,) components) of WGS84 through ECEF points (m): one Bowring step.

    Below 1e-9 rad from the exact normal within 50 km of the surface.
    """
    p = np.sqrt(x * x + y * y)
    t = (geodesy.WGS84_A_M / geodesy.WGS84_B_M) * z / p
    cb = 1.0 / np.sqrt(1.0 + t * t)
    sb = t * cb
    num = z + (geodesy.WGS84_EP2 * geodesy.WGS84_B_M) * sb * sb * sb
    den = p - (geodesy.WGS84_E2 * geodesy.WGS84_A_M) * cb * cb * cb
    inv = 1.0 / np.sqrt(num * num + den * den)
    clat_p = den * inv / p
    return clat_p * x, clat_p * y, num * inv


def excess_derivatives(chord_m, site_h_m, target_h_m, radius_m, n0, scale_height_m):
    """(dX/dchord, dX/dh_target, dX/dradius) of the excess X of :func:`refraction.slant_excess_m`.

    Its Gauss-Legendre sum (on DERIVATIVE_NODES nodes) differentiated node by node: with
    ``d2(u) = (1-u) h0 (2R + h0) + u h1 (2R + h1) - u (1-u) c^2`` and
    ``q = sqrt(R^2 + d2)`` each node's ``exp(-(q - R)/H)`` moves by
    ``-exp(..)/(2 H q)`` per unit of d2; the sums over the nodes of that
    factor, and of it times ``u`` and ``u (1-u)``, give every derivative.
    """
    c, h0, h1, R = chord_m, site_h_m, target_h_m, radius_m
    H = scale_height_m
    a0, a1, c2, R2 = h0 * (2.0 * R + h0), h1 * (2.0 * R + h1), c * c, R * R
    s0, s1, su, suu = (np.zeros(c.shape) for _ in range(4))
    d2, q = np.empty(c.shape), np.empty(c.shape)
    for u, w in zip(_U3.tolist(), _W3.tolist()):
        np.multiply(1.0 - u, a0, out=d2)
        d2 += u * a1
        d2 -= (u * (1.0 - u)) * c2
        np.add(R2, d2, out=q)
        np.sqrt(q, out=q)
        we = d2 / (q + R)
        we *= -1.0 / H
        np.exp(we, out=we)
        we *= w
        s0 += we
        we /= q                                  # w exp(..) / q
        s1 += we
        su += u * we
        suu += (u * (1.0 - u)) * we
    K = 1e-6 * n0
    x_c = K * (s0 + c2 * suu / H)
    x_h = K * c * (-(h1 + R) / H) * su
    x_r = K * c * (-(h0 * (s1 - su) + h1 * su + R * s1 - s0) / H)
    return x_c, x_h, x_r


def sin_cos_deg(angle_deg):
    """(sin, cos) of angles in degrees from one tangent of the half angle (numpy's tan is
    vectorised where its sin and cos are not); within a few 1e-16 of them."""
    t = np.tan((0.5 * _DEG) * np.asarray(angle_deg, dtype=float))
    inv = 1.0 / (1.0 + t * t)
    return 2.0 * t * inv, (1.0 - t * t) * inv


def radius_of_sin_cos_m(frames, ridx, sin_az, cos_az):
    """Euler radius of curvature (m) of WGS84 at each radar ``ridx`` in the azimuth of sine ``sin_az`` and
    cosine ``cos_az``: :func:`pipeline.estimate.refraction._frames_radius` with the sine and cosine of
    :func:`sin_cos_deg` (a few 1e-16 relative apart)."""
    return 1.0 / (cos_az * cos_az * frames.inv_m[ridx] + sin_az * sin_az * frames.inv_n[ridx])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@dataclass
class GroupSites:
    """Each group's site frame and fragment normal as contiguous (G,) components (made once per model part)."""

    ecef: tuple                   # the site, ECEF m
    up: tuple                     # its unit up, east, north (ECEF)
    east: tuple
    north: tuple
    inv_m: np.ndarray             # 1 / meridian radius, 1/m
    inv_n: np.ndarray             # 1 / prime vertical radius, 1/m
    h_m: np.ndarray               # site height, m
    normal: tuple                 # the fragment's unit normal (ECEF)

    def piece(self, rows: slice) -> GroupSites:
        """The sites of the groups ``rows``."""
        def cut(v):
            return tuple(x[rows] for x in v)
        return GroupSites(cut(self.ecef), cut(self.up), cut(self.east), cut(self.north), self.inv_m[rows],
                          self.inv_n[rows], self.h_m[rows], cut(self.normal))


def group_sites(frames, ridx, n_ecef) -> GroupSites:
    """:class:`GroupSites` of groups of radars ``ridx`` (indices into ``frames``) with normals ``n_ecef`` (G, 3)."""
    def parts(a):
        return tuple(np.ascontiguousarray(a[ridx, i]) for i in range(3))
    return GroupSites(parts(frames.ecef), parts(frames.up), parts(frames.east), parts(frames.north),
                      frames.inv_m[ridx], frames.inv_n[ridx], frames.h_m[ridx],
                      tuple(np.ascontiguousarray(n_ecef[:, i]) for i in range(3)))


# Groups per piece of model_derivatives_stacked: its some hundred passes then run over
# arrays that stay in the CPU's cache (about 1.4x faster than over a part of 30k groups).
PIECE_GROUPS = 8192


def model_derivatives_stacked(st: PointState, sites: GroupSites, scale_height_m, with_n0: bool) -> np.ndarray:
    """(G, 5): :func:`model_derivatives` as columns, made piece by piece (PIECE_GROUPS groups; every
    group's derivatives are its own, so the pieces give the same bits)."""
    G = len(st.chord_m)
    out = np.empty((G, 5))
    for lo in range(0, G, PIECE_GROUPS):
        rows = slice(lo, min(lo + PIECE_GROUPS, G))
        for i, column in enumerate(model_derivatives(st.piece(rows), sites.piece(rows), scale_height_m, with_n0)):
            out[rows, i] = column
    return out


def model_derivatives(st: PointState, sites: GroupSites, scale_height_m, with_n0: bool):
    """(de/d_az per deg, de/d_range_bias per m, de/d_gain, de/dh per m, de/dN0 per N-unit), each (G,).

    ``sites`` the groups' site frames and fragment normals (:func:`group_sites`);
    ``with_n0``: the refractivity is a parameter (else its column is zero).
    """
    c = st.chord_m
    inv_c = 1.0 / c
    p = (st.p_ecef[:, 0], st.p_ecef[:, 1], st.p_ecef[:, 2])
    u = tuple((p[i] - sites.ecef[i]) * inv_c for i in range(3))
    up, n = sites.up, sites.normal
    sin_el = _dot(u, up)
    cos_el = np.sqrt(np.maximum(1.0 - sin_el * sin_el, 1e-30))
    t_scale = c / cos_el
    T = tuple((up[i] - sin_el * u[i]) * t_scale for i in range(3))
    # (The evaluation's own, when it made the Euler radius: the same bits.)
    sa, ca = st.sin_cos_az if st.sin_cos_az is not None else sin_cos_deg(st.az_deg)
    a_scale = c * cos_el
    A = tuple((ca * sites.east[i] - sa * sites.north[i]) * a_scale for i in range(3))
    nu = ellipsoid_normal(*p)
    inv_nu_t = 1.0 / _dot(nu, T)
    n_t = _dot(n, T)
    e_c = _dot(n, u) - n_t * _dot(nu, u) * inv_nu_t
    e_az = _dot(n, A) - n_t * _dot(nu, A) * inv_nu_t
    e_h = n_t * inv_nu_t
    e_n0 = np.zeros(len(c))
    if st.n0 is not None:
        site_h = sites.h_m
        if st.n0 != 0.0:
            n0, X = st.n0, st.slant_m - c
            X_c, X_h, X_r = excess_derivatives(c, site_h, st.h_m, st.radius_m, n0, scale_height_m)
        else:                     # the chord is the slant range: the excess per N-unit is that of N0 = 1
            n0, X = 1.0, refr_mod.slant_excess_m(c, site_h, st.h_m, st.radius_m, 1.0, scale_height_m)
            X_c = X_h = X_r = np.zeros(len(c))
        e_c = e_c / (1.0 + X_c)
        # dR/daz of R = 1 / (cos^2 az / M + sin^2 az / N), per radian.
        dr_daz = -st.radius_m ** 2 * 2.0 * sa * ca * (sites.inv_n - sites.inv_m)
        e_az = e_az - e_c * X_r * dr_daz
        e_h = e_h - e_c * X_h
        if with_n0:
            e_n0 = -e_c * X / n0
    # slant = (slant_c (1 + g_b) - d_r - a) / (1 + g_b + d_g); azimuth = az_c - d_az.
    e_r = -e_c / st.gain_denominator
    return -_DEG * e_az, e_r, e_r * st.slant_m, e_h, e_n0
