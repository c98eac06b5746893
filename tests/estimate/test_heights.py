"""Height-model Jacobian columns: the tan(elevation) x dh rule and exact re-placement."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import geodesy
from pipeline.estimate import atmosphere as atm
from pipeline.estimate.height_terms import cross_track_per_height, height_columns, height_derivatives
from pipeline.estimate.heights import HeightModel
from pipeline.estimate.model import Network
from pipeline.store.sites import Site


def _network():
    return Network([Site("A", 55.0, 37.0, 200.0), Site("B", 56.0, 39.0, 150.0)])


def test_ground_shift_is_tan_elevation_times_dh():
    net = _network()
    r, az, h = np.array([150e3, 60e3]), np.array([30.0, 200.0]), np.array([10668.0, 10668.0])
    ridx = np.array([0, 0])
    # Unit vector along the line of sight on the ground (radial), as the "normal".
    x, y, z = net.frames.polar_to_ecef(ridx, r, az, h)
    e, n, u = geodesy.ecef_to_enu(x, y, z, 55.0, 37.0, 200.0)
    radial = np.stack([np.sin(np.radians(az)), np.cos(np.radians(az))], -1)
    basis = geodesy.enu_basis(55.0, 37.0)
    n_ecef = radial[:, :1] * basis[0] + radial[:, 1:] * basis[1]
    per_m = cross_track_per_height(net, ridx, r, az, h, n_ecef)
    el = np.arctan2(u, np.hypot(e, n))
    # -tan(el) at the radar, less the Earth's curvature over the path (a few per cent at 150 km).
    assert per_m == pytest.approx(-np.tan(el), rel=0.15)
    shift_300m = per_m[0] * 300.0
    assert -25.0 < shift_300m < -15.0                       # method.md: ~20 m at 150 km, FL350


def test_height_derivatives_match_the_physics():
    m = HeightModel(qnh_hpa=1013.25, isa_deviation_k=0.0)
    d = height_derivatives(m, ["qnh_hpa", "isa_deviation_k", "geoid_offset_m"], np.array([0.0, 35000.0]))
    # ~8.3 m per hPa at sea level (R T0 / g0 / p0); 1 m per m of geoid; dT lifts FL350 ~37 m per K.
    assert d[0, 0] == pytest.approx(atm.R_AIR * atm.T0_K / atm.G0_MS2 / 1013.25, rel=0.01)
    np.testing.assert_allclose(d[:, 2], 1.0, atol=1e-9)
    assert 30.0 < d[1, 1] < 45.0 and abs(d[0, 1]) < 1e-6


def test_columns_equal_brute_force_replacement():
    net = _network()
    m = HeightModel(isa_deviation_k=5.0)
    ft = np.array([30000.0, 20000.0])
    h = m.height_m(ft)
    polar = np.stack([np.array([120e3, 200e3]), np.array([45.0, 270.0]), h], -1)
    ridx = np.array([0, 1])
    normal = np.stack([np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])])
    cols = height_columns(net, m, ["isa_deviation_k"], ridx, polar, normal, ft)
    m2 = HeightModel(isa_deviation_k=6.0)
    p0 = np.stack(net.frames.polar_to_ecef(ridx, polar[:, 0], polar[:, 1], h), -1)
    p1 = np.stack(net.frames.polar_to_ecef(ridx, polar[:, 0], polar[:, 1], m2.height_m(ft)), -1)
    brute = np.einsum("gi,gi->g", p1 - p0, normal)
    np.testing.assert_allclose(cols[:, 0], brute, rtol=2e-3, atol=1e-3)
