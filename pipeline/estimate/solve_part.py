"""One part of the solver's exact model (:func:`pipeline.estimate.solve_base.model`): its groups' values and states.

Entry point: :class:`PartModel` (the model cuts the selected groups, sorted by
radar, into parts evaluated on threads).  A part places its groups itself
(:meth:`PartModel.place`, per radar as polar_to_ecef would), so that an
evaluation near the previous one (or near the origin) starts its elevation
solve from that one's offsets.  Units: metres, degrees of azimuth, N-units.
"""
from __future__ import annotations

import numpy as np

from pipeline import geodesy
from pipeline.estimate import joint as joint_mod
from pipeline.estimate.refraction import chord_from_slant_m
from pipeline.estimate.solve_jacobian import (PointState, group_sites, model_derivatives_stacked,
                                              radius_of_sin_cos_m, sin_cos_deg)

# An evaluation within these of the part's previous one (largest azimuth and chord change) starts
# its elevation solve from that one's offsets of the sine of elevation from the Euler sphere
# (they vary with azimuth and range far more slowly than they are large: the start is then
# within micrometres, where one Newton step leaves far less than the two a cold start's metres
# need).  False: every evaluation from the sphere with two steps (the releases before).
WARM_ELEVATION = True
WARM_AZIMUTH_DEG = 0.5
WARM_CHORD_M = 1000.0


class PartModel:
    """The exact model on the selected groups ``sel[rows]`` (rows sorted by radar).

    :meth:`e` returns the values and the state its derivatives are formed
    from (:meth:`derivatives`).
    """

    def __init__(self, problem, rows: np.ndarray, h_model_m: np.ndarray | None = None,
                 normals: np.ndarray | None = None):
        network, biases, al = problem.network, problem.biases, problem.al
        names, joint = problem.global_names, problem.joint
        sel = problem.sel[rows]
        self.network, self.names = network, names
        self.ridx = ridx = al.g_radar[sel]
        r_c, az_c, h_c = al.g_polar[sel, 0], al.g_polar[sel, 1], al.g_polar[sel, 2]
        self.r_c, self.az_c, self.h_c = r_c, az_c, h_c
        # ``normals``: the alignment's (F, 3) fragment normals, when the caller made them.  Rows of
        # (n, 3) arrays gathered by np.take (the same copy, about 4x faster than fancy indexing).
        self.n_ecef = np.take(al.normal_ecef() if normals is None else normals, al.g_fid[sel], axis=0)
        self.y = al.g_y[sel]
        self.g_b = biases.range_gain[ridx]
        frames, self.refr = network.frames, network.refraction
        # The alignment's centroids: what placing their polar coordinates again gives, within
        # its round trip (a few nanometres), without the elevation solve.
        self.p0 = np.take(np.asarray(al.g_ecef, dtype=float), sel, axis=0)
        self.slant_c = self.refr.slant_m(frames, ridx, r_c, az_c, h_c) if self.refr is not None else r_c
        self.site_h = frames.h_m[ridx]
        self.i_n0 = names.index("refractivity_n0") if "refractivity_n0" in names else None
        self.p_ft = joint.pressure_ft[sel] if joint is not None and joint.pressure_ft is not None else None
        self.p_share = joint.pressure_share[sel] if self.p_ft is not None else None
        self.p_place = (joint.pressure_place[sel] if self.p_ft is not None and joint.pressure_place is not None
                        else None)
        # The current height model's heights of these groups (made once per solve by
        # model()): the same for every trial; None: the height shift makes them.
        self.h_model_m = h_model_m
        self.radius = RadiusOfAzimuth(frames, ridx)
        # At no increment, e is the origin (not evaluated); False: every point evaluated (the
        # forward differences take their steps from an evaluation).
        self.origin_kept = True
        self._at_origin = None
        self.sites = None              # the groups' site frames, made for the first derivatives
        bounds = np.searchsorted(self.ridx, np.arange(len(network.frames.h_m) + 1))
        # Each radar's run of groups (rows sorted by radar), as polar_to_ecef would cut them.
        self.site_runs = ([(int(r), slice(int(bounds[r]), int(bounds[r + 1])))
                           for r in np.flatnonzero(np.diff(bounds))]
                          if np.all(self.ridx[1:] >= self.ridx[:-1]) else None)
        self._elevation = None         # (chord m, azimuth deg, sine-of-elevation offsets) of the last placement

    def e(self, d_az, d_r, d_g, d_glob=None, a=None, extra_h_m=0.0):
        if (self.origin_kept and extra_h_m == 0.0
                and not any(np.any(v) for v in (d_az, d_r, d_g, d_glob, a) if v is not None)):
            return self.origin()
        names, refr, frames = self.names, self.refr, self.network.frames
        den = 1.0 + self.g_b + d_g
        s_new = (self.slant_c * (1.0 + self.g_b) - d_r - (0.0 if a is None else a)) / den
        h_new = self.h_c + extra_h_m
        chord = s_new
        if d_glob is not None and len(names):
            h_new = h_new + joint_mod.height_shift_m(self.network, names, d_glob, self.p_ft, self.p_share,
                                                     self.p_place, current_m=self.h_model_m)
        az = self.az_c - d_az
        radius = n0 = sin_cos = None
        if refr is not None:
            n0 = refr.n0 + (d_glob[self.i_n0] if self.i_n0 is not None and d_glob is not None else 0.0)
            # Refraction.chord_m, with the Euler radius of this azimuth kept for
            # the Jacobian's columns that do not move the azimuth.
            radius, sin_cos = self.radius(d_az, az)
            if n0 != 0.0:
                chord = chord_from_slant_m(s_new, self.site_h, h_new, radius, n0, refr.scale_height_m)
        p = self.place(chord, az, h_new)
        value = self.y + np.einsum("gi,gi->g", p - self.p0, self.n_ecef)
        shape = s_new.shape
        return value, PointState(p, np.broadcast_to(chord, shape), s_new, np.broadcast_to(h_new, shape),
                                 np.broadcast_to(az, shape), np.broadcast_to(den, shape), radius, n0, sin_cos)

    def place(self, chord_m, azimuth_deg, h_m, warm: bool | None = None) -> np.ndarray:
        """(G, 3) ECEF m of the groups at straight chords ``chord_m``, azimuths ``azimuth_deg`` and heights
        ``h_m``: :meth:`pipeline.geodesy.SiteFrames.polar_to_ecef` (the same bits from a cold start).

        ``warm`` (default WARM_ELEVATION): from the previous placement's elevation offsets when
        it was within WARM_AZIMUTH_DEG and WARM_CHORD_M, with one Newton step instead of two.
        """
        chord_m, azimuth_deg, h_m = (np.ascontiguousarray(np.broadcast_to(v, self.ridx.shape), dtype=float)
                                     for v in (chord_m, azimuth_deg, h_m))
        # Before the part's first placement, the alignment's own (the origin's, not evaluated).
        prev = self._elevation or (self.r_c, self.az_c, None)
        start = None
        # (Rows not sorted by radar, no part of the solver's: every placement cold.)
        if self.site_runs is not None and (WARM_ELEVATION if warm is None else warm):
            with np.errstate(invalid="ignore"):
                near = (np.max(np.abs(azimuth_deg - prev[1]), initial=0.0) <= WARM_AZIMUTH_DEG
                        and np.max(np.abs(chord_m - prev[0]), initial=0.0) <= WARM_CHORD_M)
            start = (prev[2] if prev[2] is not None else self._origin_offsets()) if near else None
        offset = np.empty(len(chord_m))
        p = np.stack(self.network.frames.polar_to_ecef(self.ridx, chord_m, azimuth_deg, h_m,
                                                       1 if start is not None else 2,
                                                       sin_el_offset=start, offset_out=offset), -1)
        # A group without a position (NaN) starts the next placement from the sphere.
        offset[~np.isfinite(offset)] = 0.0
        self._elevation = (chord_m, azimuth_deg, offset)
        return p

    def _origin_offsets(self) -> np.ndarray:
        """(G,) the sine-of-elevation offsets from the Euler sphere of the origin's placement ``p0`` (at the
        chords ``r_c``): its elevation's sine against the sphere's start of :meth:`place`."""
        frames = self.network.frames
        saz, caz = geodesy.sin_cos(self.az_c * geodesy._DEG)
        offset = np.empty(len(self.r_c))
        for r, s in self.site_runs:
            rs = frames.euler_radius_m(r, saz[s], caz[s]) + frames.h_m[r]
            rt = rs - frames.h_m[r] + self.h_c[s]
            chord = self.r_c[s]
            sphere = np.clip((rt * rt - rs * rs - chord * chord) / (2.0 * chord * rs), -1.0, 1.0)
            offset[s] = (self.p0[s] - frames.ecef[r]) @ frames.up[r] / chord - sphere
        offset[~np.isfinite(offset)] = 0.0
        return offset

    def origin(self):
        """:meth:`e` at no increment: the alignment's own placement of the centroids, ``p0``.

        Evaluated, the chord would be re-formed from the slant range that was formed
        from it, and the point placed again: ``p0`` and ``y`` within the refraction's
        round trip (nanometres), at the cost of one evaluation.
        """
        if self._at_origin is None:
            refr, den = self.refr, 1.0 + self.g_b
            n0 = radius = sin_cos = None
            if refr is not None:
                n0, (radius, sin_cos) = refr.n0, self.radius(np.zeros(len(self.r_c)), self.az_c)
            chord = self.r_c if refr is None or n0 != 0.0 else self.slant_c
            value = self.y + np.einsum("gi,gi->g", self.p0 - self.p0, self.n_ecef)   # NaN where p0 is
            self._at_origin = value, PointState(self.p0, chord, self.slant_c * den / den, self.h_c, self.az_c,
                                                den, radius, n0, sin_cos)
        return self._at_origin

    def derivatives(self, st: PointState) -> np.ndarray:
        """(G, 5): de/d_az, de/d_r, de/d_g, de/dh, de/dN0 at the point of ``st``."""
        scale_h = self.refr.scale_height_m if self.refr is not None else 0.0
        if self.sites is None:
            self.sites = group_sites(self.network.frames, self.ridx, self.n_ecef)
        return model_derivatives_stacked(st, self.sites, scale_h, self.i_n0 is not None)


class RadiusOfAzimuth:
    """The Euler radius of each group's corrected azimuth, kept for the last two azimuth increments,
    with the azimuth's (sine, cosine) it was made from (the Jacobian's, at the same azimuth).

    Two: a Jacobian moves the azimuth for one column and then evaluates the
    other columns at the current point's azimuth again.
    """

    KEEP = 2

    def __init__(self, frames, ridx):
        self.frames, self.ridx, self.kept = frames, ridx, []

    def __call__(self, d_az, az):
        """(radius m (G,), (sin, cos) of ``az``) at the azimuths ``az`` = the centroids' minus ``d_az`` (deg)."""
        d_az = np.asarray(d_az, dtype=float)
        for i, (old, value) in enumerate(self.kept):
            if old.shape == d_az.shape and np.array_equal(old, d_az):
                self.kept.insert(0, self.kept.pop(i))
                return value
        sin_cos = sin_cos_deg(az)
        value = radius_of_sin_cos_m(self.frames, self.ridx, *sin_cos), sin_cos
        self.kept = [(d_az.copy(), value)] + self.kept[:self.KEEP - 1]
        return value
