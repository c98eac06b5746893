"""Tropospheric range excess on WGS84, against an independent integration along the chord."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import geodesy
from pipeline.estimate import refraction as rf

SITE = (55.0, 37.0, 200.0)


def excess_by_exact_heights(chord_m, azimuth_deg, target_h_m, n0=315.0, h_scale=7350.0):
    """1e-6 * integral of N along the straight chord, heights from exact WGS84 (20 001 points)."""
    o = np.array(geodesy.geodetic_to_ecef(*SITE))
    p = np.array(geodesy.polar_to_ecef(*SITE, chord_m, azimuth_deg, target_h_m))
    u = np.linspace(0.0, 1.0, 20001)
    pts = o[:, None] * (1.0 - u) + p[:, None] * u
    h = geodesy.ecef_to_geodetic(*pts)[2]
    return 1e-6 * n0 * chord_m * np.trapezoid(np.exp(-h / h_scale), u)


CASES = [(20e3, 30.0, 10000.0), (100e3, 0.0, 10000.0), (200e3, 120.0, 8000.0),
         (250e3, 90.0, 9000.0), (300e3, 45.0, 11000.0), (300e3, 200.0, 3000.0)]


@pytest.mark.parametrize("chord, az, h", CASES)
def test_excess_matches_independent_wgs84_integration(chord, az, h):
    model = rf.slant_excess_m(chord, SITE[2], h, rf.euler_radius_m(SITE[0], az))
    assert model == pytest.approx(excess_by_exact_heights(chord, az, h), abs=0.005)


def test_excess_sizes():
    steep = rf.slant_excess_m(12e3, 200.0, 10000.0, 6.38e6)      # ~56 deg up
    assert 2.0 < steep < 5.0                                     # a few metres
    low = rf.slant_excess_m(np.array([200e3, 250e3, 300e3]), 200.0, np.array([6000.0, 9000.0, 11000.0]),
                            rf.euler_radius_m(SITE[0], 0.0))
    assert np.all((low > 30.0) & (low < 70.0))
    # Proportional to N0; zero refractivity, no excess.
    assert rf.slant_excess_m(250e3, 200.0, 9000.0, 6.38e6, n0=330.0) == pytest.approx(
        rf.slant_excess_m(250e3, 200.0, 9000.0, 6.38e6) * 330.0 / 315.0, rel=1e-12)


def test_straight_up_is_analytic():
    # Vertical from h0 to h1: integral = N0 H (exp(-h0/H) - exp(-h1/H)).
    h0, h1, H = 100.0, 10100.0, 7350.0
    expected = 1e-6 * 315.0 * H * (np.exp(-h0 / H) - np.exp(-h1 / H))
    assert rf.slant_excess_m(h1 - h0, h0, h1, 6.37e6) == pytest.approx(expected, rel=1e-9)


def test_inverse_round_trip_below_a_millimetre():
    rng = np.random.default_rng(3)
    chord = rng.uniform(5e3, 400e3, 5000)
    h1 = rng.uniform(300.0, 12500.0, 5000)
    radius = rf.euler_radius_m(SITE[0], rng.uniform(0.0, 360.0, 5000))
    ok = np.abs(h1 - SITE[2]) < chord
    chord, h1, radius = chord[ok], h1[ok], radius[ok]
    slant = chord + rf.slant_excess_m(chord, SITE[2], h1, radius)
    back = rf.chord_from_slant_m(slant, SITE[2], h1, radius)
    assert np.max(np.abs(back - chord)) < 1e-3


def test_refraction_on_site_frames_round_trip():
    frames = geodesy.SiteFrames([55.0, 56.0], [37.0, 39.0], [200.0, 80.0])
    model = rf.Refraction()
    idx = np.array([0, 1, 1])
    chord, az, h = np.array([150e3, 280e3, 60e3]), np.array([10.0, 250.0, 90.0]), np.array([9e3, 11e3, 4e3])
    slant = model.slant_m(frames, idx, chord, az, h)
    assert np.all(slant - chord > 5.0)
    np.testing.assert_allclose(model.chord_m(frames, idx, slant, az, h), chord, atol=1e-3)
    assert np.all(rf.Refraction(n0=0.0).chord_m(frames, idx, slant, az, h) == slant)


def _input_range():
    """The inputs' whole range on a grid: chord 0.5-450 km, target -500 m to 15 km, site -100 m
    to 3 km, N0 0-450, H 5-10 km, two Euler radii; only chords at least the height difference."""
    grid = np.meshgrid(np.geomspace(500.0, 450e3, 40), np.linspace(-500.0, 15000.0, 17),
                       np.linspace(-100.0, 3000.0, 5), np.array([0.0, 150.0, 315.0, 450.0]),
                       np.array([5000.0, 7350.0, 10000.0]), np.array([6.335e6, 6.39e6]), indexing="ij")
    r, h1, h0, n0, scale, radius = (g.ravel() for g in grid)
    ok = np.abs(h1 - h0) <= r
    return r[ok], h1[ok], h0[ok], n0[ok], scale[ok], radius[ok]


def _by_scale_height(fn, scale, *arrays):
    """fn(*arrays, H) per scale height (a scalar argument of the functions), joined in input order."""
    out = np.empty(len(scale))
    for h in np.unique(scale):
        m = scale == h
        out[m] = fn(*(a[m] for a in arrays), h)
    return out


def test_fast_excess_is_the_reference_integral_over_the_input_range():
    r, h1, h0, n0, scale, radius = _input_range()
    fast = _by_scale_height(rf.slant_excess_m, scale, r, h0, h1, radius, n0)
    ref = _by_scale_height(rf._reference_slant_excess_m, scale, r, h0, h1, radius, n0)
    assert ref.max() > 300.0                                  # the grazing 450 km chords are in
    assert np.max(np.abs(fast - ref)) < 1e-9


def test_excess_slope_is_the_reference_integral_s_derivative_over_the_input_range():
    """The slope the chord's Newton step and the placement state use
    against a central difference of the node-by-node reference excess (0.5 m either side)."""
    r, h1, h0, n0, scale, radius = _input_range()
    slope = _by_scale_height(lambda *a: rf._excess_m(*a[:4], a[4], a[5], slope=True)[1],
                             scale, r, h0, h1, radius, n0)
    step = 0.5
    ahead = _by_scale_height(rf._reference_slant_excess_m, scale, r + step, h0, h1, radius, n0)
    behind = _by_scale_height(rf._reference_slant_excess_m, scale, r - step, h0, h1, radius, n0)
    difference = (ahead - behind) / (2.0 * step)
    assert np.abs(difference).max() > 5e-4                    # steep and grazing slopes are in
    assert np.max(np.abs(slope - difference)) < 1e-11
    assert np.all(slope[n0 == 0.0] == 0.0)


def test_newton_chord_is_the_reference_root_over_the_input_range():
    """One Newton step from the midpoint-height start: < 1e-4 m from the reference's exact root.

    (The first fixed point, two iterations from the slant range, is itself up to 1.2 mm from
    that root at the grazing 450 km corner with N0 = 450, H = 5 km.)"""
    r, h1, h0, n0, scale, radius = _input_range()
    slant = r + _by_scale_height(rf._reference_slant_excess_m, scale, r, h0, h1, radius, n0)
    fast = _by_scale_height(rf.chord_from_slant_m, scale, slant, h0, h1, radius, n0)
    converged = _by_scale_height(lambda *a: rf._reference_chord_from_slant_m(*a, iterations=5),
                                 scale, slant, h0, h1, radius, n0)
    assert np.max(np.abs(converged - r)) < 1e-8               # the reference root is the true chord
    assert np.max(np.abs(fast - r)) < 1e-4
    two = _by_scale_height(rf._reference_chord_from_slant_m, scale, slant, h0, h1, radius, n0)
    assert np.max(np.abs(fast - two)) < 1.5e-3
    assert np.all(fast[n0 == 0.0] == slant[n0 == 0.0])


def test_frames_radius_is_the_euler_radius():
    frames = geodesy.SiteFrames([55.0, -20.0], [37.0, 140.0], [200.0, 10.0])
    az = np.concatenate([np.random.default_rng(4).uniform(-360.0, 720.0, 2000), np.arange(0.0, 361.0, 45.0)])
    for k, lat in enumerate((55.0, -20.0)):
        np.testing.assert_allclose(rf._frames_radius(frames, np.full(len(az), k), az),
                                   rf.euler_radius_m(lat, az), rtol=1e-14)
        assert rf._frames_radius(frames, k, 30.0) == pytest.approx(float(rf.euler_radius_m(lat, 30.0)), rel=1e-14)
