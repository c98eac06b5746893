"""Jacobian columns of the height model for the bias solve (estimated atmosphere).

A plot placed from slant range r with a height wrong by dh moves on the ground
along the radar's line of sight by about -tan(elevation) * dh (method.md,
"What a height error does").  Radars see one fragment at different elevations,
so a shared height error is not any radar's range bias: the fragments observe
the atmosphere.  These functions give, per (fragment, radar) group, the change
of the group's cross-track coordinate per unit of each height-model parameter,
by exact WGS84 re-placement of the group's centroid (no small-angle formula):

    d e_g / d theta = < P(r_c, az_c, h_c + dh/dtheta * step) - P(r_c, az_c, h_c), n_f > / step

with dh/dtheta from :class:`pipeline.estimate.heights.HeightModel` at the
centroid's pressure altitude, place and time.  Units: metres of cross-track per
unit of the parameter (hPa, K, m, per 100 km, per hour).  The solve itself
differentiates its exact model instead (:func:`pipeline.estimate.solve_base.model`
with :func:`pipeline.estimate.joint.height_shift_m`, which also re-forms the
chord with refraction at the new height); these columns are the independent
reference of what a height parameter does to a group (tests), and
:func:`height_derivatives` is the Jacobian of the ADS-B height-model fit
(:mod:`pipeline.estimate.adsb_heights`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.estimate.heights import HeightModel
from pipeline.estimate.model import Network

# Finite-difference steps per parameter kind: small against the parameter's
# plausible range, large against rounding (heights change by ~0.1-10 m).
STEPS = {"qnh": 0.1, "isa_deviation": 0.1, "geoid": 1.0}


def cross_track_per_height(network: Network, ridx, range_m, azimuth_deg, h_m, normal_ecef,
                           step_m: float = 1.0):
    """Cross-track metres per metre of height error of centroids seen by radars ``ridx``."""
    p0 = np.stack(network.frames.polar_to_ecef(ridx, range_m, azimuth_deg, h_m), -1)
    p1 = np.stack(network.frames.polar_to_ecef(ridx, range_m, azimuth_deg, h_m + step_m), -1)
    return np.einsum("gi,gi->g", p1 - p0, normal_ecef) / step_m


def height_derivatives(model: HeightModel, params: list[str], pressure_altitude_ft, lat_deg=None,
                       lon_deg=None, time_s=None) -> np.ndarray:
    """(G, P) metres of height per unit of each parameter at the given plots (central differences)."""
    out = []
    for name in params:
        step = next(v for k, v in STEPS.items() if name.startswith(k))
        base = getattr(model, name)
        hi = dataclasses.replace(model, **{name: base + step})
        lo = dataclasses.replace(model, **{name: base - step})
        out.append((hi.height_m(pressure_altitude_ft, lat_deg, lon_deg, time_s)
                    - lo.height_m(pressure_altitude_ft, lat_deg, lon_deg, time_s)) / (2.0 * step))
    return np.stack(out, -1)


def height_columns(network: Network, model: HeightModel, params: list[str], ridx, centroid_polar,
                   normal_ecef, centroid_pressure_altitude_ft, lat_deg=None, lon_deg=None,
                   time_s=None) -> np.ndarray:
    """(G, P) Jacobian of the groups' cross-track coordinates on the height-model parameters."""
    r_c, az_c, h_c = centroid_polar[:, 0], centroid_polar[:, 1], centroid_polar[:, 2]
    per_m = cross_track_per_height(network, ridx, r_c, az_c, h_c, normal_ecef)
    dh = height_derivatives(model, params, centroid_pressure_altitude_ft, lat_deg, lon_deg, time_s)
    return per_m[:, None] * dh
