"""The elevation solve's offset slopes (pipeline.elevation_slopes, and 2 offset / r in the chord) against finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.geodesy import SiteFrames, sin_cos


@pytest.mark.parametrize("lat_deg", [10.0, 55.0, 70.0])
def test_offset_slopes_match_finite_differences(lat_deg):
    frames = SiteFrames([lat_deg], [37.0], [280.0])
    rng = np.random.default_rng(3)
    n = 20_000
    chord_m = rng.uniform(20e3, 4.5e5, n)
    azimuth_deg = rng.uniform(0.0, 360.0, n)
    h_m = np.minimum(rng.uniform(0.0, 13e3, n), 280.0 + 0.2 * chord_m + chord_m ** 2 / 1.3e7)

    def offset(r, az, slope=None):
        saz, caz = sin_cos(np.radians(az))
        out = np.empty(n)
        frames.solve_trig(0, r, saz, caz, frames.euler_radius_m(0, saz, caz), h_m, 1, True,
                          offset_out=out, slope_out=slope)
        return out

    per_az = np.empty(n)
    solved = offset(chord_m, azimuth_deg, per_az)
    per_m = 2.0 * solved / chord_m
    step_deg = 1e-3
    fd_az = (offset(chord_m, azimuth_deg + step_deg) - offset(chord_m, azimuth_deg - step_deg)) / (
        2.0 * np.radians(step_deg))
    fd_m = (offset(chord_m + 1.0, azimuth_deg) - offset(chord_m - 1.0, azimuth_deg)) / 2.0
    assert np.abs(fd_az).max() > 1e-6 and np.abs(fd_m).max() > 1e-11     # slopes that matter
    # As displacements (times the chord): within 0.05 mm a degree and 0.1 mm a 300 m step.
    np.testing.assert_allclose((per_az - fd_az) * chord_m * np.radians(1.0), 0.0, atol=5e-5)
    np.testing.assert_allclose((per_m - fd_m) * chord_m * 300.0, 0.0, atol=1e-4)


def test_radius_per_azimuth_matches_finite_differences():
    frames = SiteFrames([48.0], [2.0], [100.0])
    az = np.linspace(0.0, 359.0, 720)
    saz, caz = sin_cos(np.radians(az))
    per = frames.radius_per_azimuth_m(0, saz, caz, frames.euler_radius_m(0, saz, caz))
    e = 1e-4
    up, down = (frames.euler_radius_m(0, *sin_cos(np.radians(az + s))) for s in (e, -e))
    np.testing.assert_allclose(per, (up - down) / (2.0 * np.radians(e)), rtol=0, atol=0.05)
    assert np.abs(per).max() > 1e4
