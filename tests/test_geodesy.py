"""Tests of the WGS84 geometry (pipeline.geodesy): known values, pyproj, round trips."""
from __future__ import annotations

import numpy as np
import pytest
from pyproj import Transformer

from pipeline import geodesy

A = 6378137.0
B = 6356752.314245179          # WGS84 semi-minor axis


def wrap180(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def to_ecef():
    return Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def topocentric(lat0, lon0, h0):
    """pyproj's ECEF -> topocentric ENU at (lat0, lon0, h0)."""
    return Transformer.from_pipeline(
        f"+proj=topocentric +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r} +ellps=WGS84")


def random_points(rng, n, lat=(-90.0, 90.0), h=(-500.0, 50000.0)):
    return (rng.uniform(*lat, n), rng.uniform(-180.0, 180.0, n), rng.uniform(*h, n))


# ----------------------------------------------------------------------------------------
# geodetic <-> ECEF

@pytest.mark.parametrize("lat, lon, h, xyz", [
    (0.0, 0.0, 0.0, (A, 0.0, 0.0)),
    (0.0, 90.0, 0.0, (0.0, A, 0.0)),
    (0.0, 180.0, 0.0, (-A, 0.0, 0.0)),
    (0.0, -90.0, 1000.0, (0.0, -(A + 1000.0), 0.0)),
    (90.0, 0.0, 0.0, (0.0, 0.0, B)),
    (-90.0, 33.0, 0.0, (0.0, 0.0, -B)),
    (90.0, 0.0, 10000.0, (0.0, 0.0, B + 10000.0)),
])
def test_geodetic_to_ecef_known_values(lat, lon, h, xyz):
    got = geodesy.geodetic_to_ecef(lat, lon, h)
    np.testing.assert_allclose(got, xyz, rtol=0, atol=1e-6)


def test_pole_z_is_the_semi_minor_axis():
    assert geodesy.WGS84_B_M == pytest.approx(6356752.314245, abs=1e-6)
    assert geodesy.geodetic_to_ecef(90.0, 0.0, 0.0)[2] == pytest.approx(6356752.314245, abs=1e-6)


def test_geodetic_to_ecef_at_45_deg_closed_form():
    # N(45) = a / sqrt(1 - e2/2); x = y (lon 45) = N cos45 cos45 = N/2; z = N (1-e2) sin45.
    e2 = geodesy.WGS84_E2
    n = A / np.sqrt(1.0 - e2 / 2.0)
    x, y, z = geodesy.geodetic_to_ecef(45.0, 45.0, 0.0)
    assert x == pytest.approx(n / 2.0, abs=1e-6)
    assert y == pytest.approx(n / 2.0, abs=1e-6)
    assert z == pytest.approx(n * (1.0 - e2) * np.sqrt(0.5), abs=1e-6)
    # Known value (e.g. from any geodesy calculator) of the radius at 45 deg.
    assert np.hypot(np.hypot(x, y), z) == pytest.approx(6367489.544, abs=1e-3)


def test_geodetic_to_ecef_matches_pyproj(to_ecef):
    rng = np.random.default_rng(1)
    lat, lon, h = random_points(rng, 20000)
    x, y, z = geodesy.geodetic_to_ecef(lat, lon, h)
    px, py, pz = to_ecef.transform(lon, lat, h)
    for a, b in ((x, px), (y, py), (z, pz)):
        assert np.max(np.abs(a - b)) <= 1e-6


def test_geodetic_to_ecef_broadcasts():
    # (z does not depend on the longitude and keeps the latitude's shape: broadcast it.)
    x, y, z = np.broadcast_arrays(*geodesy.geodetic_to_ecef(
        np.array([[10.0], [20.0]]), np.array([0.0, 5.0, 10.0]), 100.0))
    assert x.shape == (2, 3)
    for i, lat in enumerate((10.0, 20.0)):
        for j, lon in enumerate((0.0, 5.0, 10.0)):
            one = geodesy.geodetic_to_ecef(lat, lon, 100.0)
            assert (x[i, j], y[i, j], z[i, j]) == pytest.approx(one, abs=1e-9)


def test_ecef_to_geodetic_round_trip():
    rng = np.random.default_rng(2)
    lat, lon, h = random_points(rng, 20000)
    # Near the poles and the equator, and exactly on them.
    lat[:2000] = rng.uniform(89.9, 90.0, 2000)
    lat[2000:4000] = rng.uniform(-90.0, -89.9, 2000)
    lat[4000:4010] = [90.0, -90.0, 0.0, 89.9999999, -89.9999999, 1e-12, -1e-12, 45.0, 60.0, 75.0]
    h[4010:4020] = [-500.0, 50000.0] * 5
    la, lo, hh = geodesy.ecef_to_geodetic(*geodesy.geodetic_to_ecef(lat, lon, h))
    assert np.max(np.abs(la - lat)) <= 1e-9
    away = np.abs(lat) < 90.0 - 1e-6       # longitude is undefined on the axis itself
    assert np.max(np.abs(wrap180(lo - lon)[away])) <= 1e-9
    assert np.max(np.abs(hh - h)) <= 1e-6


def test_ecef_to_geodetic_on_the_axis():
    lat, lon, h = geodesy.ecef_to_geodetic(0.0, 0.0, B + 1234.5)
    assert lat == pytest.approx(90.0, abs=1e-12)
    assert h == pytest.approx(1234.5, abs=1e-6)
    lat, lon, h = geodesy.ecef_to_geodetic(0.0, 0.0, -B)
    assert lat == pytest.approx(-90.0, abs=1e-12)
    assert h == pytest.approx(0.0, abs=1e-6)


def test_ecef_to_geodetic_matches_pyproj(to_ecef):
    rng = np.random.default_rng(3)
    lat, lon, h = random_points(rng, 5000)
    px, py, pz = to_ecef.transform(lon, lat, h)
    la, lo, hh = geodesy.ecef_to_geodetic(px, py, pz)
    back = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    plo, pla, ph = back.transform(px, py, pz)
    assert np.max(np.abs(la - pla)) <= 1e-9
    assert np.max(np.abs(wrap180(lo - plo))) <= 1e-9
    # PROJ's own inverse is good to ~3e-5 m in height at 50 km; ours to 1e-6 m of the truth.
    assert np.max(np.abs(hh - ph)) <= 1e-4
    assert np.max(np.abs(hh - h)) <= 1e-6
    assert np.max(np.abs(la - lat)) <= 1e-9


def test_ellipsoid_height_matches_ecef_to_geodetic():
    rng = np.random.default_rng(4)
    lat, lon, h = random_points(rng, 20000, lat=(-89.9, 89.9))
    x, y, z = geodesy.geodetic_to_ecef(lat, lon, h)
    fast = geodesy.ellipsoid_height(x, y, z)
    assert np.max(np.abs(fast - geodesy.ecef_to_geodetic(x, y, z)[2])) <= 1e-6
    assert np.max(np.abs(fast - h)) <= 1e-6


# ----------------------------------------------------------------------------------------
# ECEF <-> ENU

def test_enu_known_values():
    # At (0, 0, 0): east = +y, north = +z, up = +x.
    e, n, u = geodesy.ecef_to_enu(A + 10.0, 20.0, 30.0, 0.0, 0.0, 0.0)
    assert (e, n, u) == pytest.approx((20.0, 30.0, 10.0), abs=1e-9)
    # At the north pole on lon 0: up = +z, north = -x, east = +y.
    e, n, u = geodesy.ecef_to_enu(-5.0, 7.0, B + 100.0, 90.0, 0.0, 0.0)
    assert (e, n, u) == pytest.approx((7.0, 5.0, 100.0), abs=1e-6)
    # The reference point itself is the origin.
    x0, y0, z0 = geodesy.geodetic_to_ecef(48.7, 2.3, 150.0)
    assert geodesy.ecef_to_enu(x0, y0, z0, 48.7, 2.3, 150.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def test_enu_basis_is_orthonormal():
    rng = np.random.default_rng(5)
    lat, lon, _ = random_points(rng, 1000)
    e, n, u = geodesy.enu_basis(lat, lon)
    m = np.stack([e, n, u], axis=-2)                       # (..., 3, 3)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-14)
    # Right-handed: east x north = up.
    np.testing.assert_allclose(np.cross(e, n), u, atol=1e-14)


def test_ecef_enu_round_trip():
    rng = np.random.default_rng(6)
    lat0, lon0, h0 = random_points(rng, 5000, h=(0.0, 2000.0))
    east, north, up = (rng.uniform(-450e3, 450e3, 5000) for _ in range(3))
    x, y, z = geodesy.enu_to_ecef(east, north, up, lat0, lon0, h0)
    e2, n2, u2 = geodesy.ecef_to_enu(x, y, z, lat0, lon0, h0)
    for a, b in ((east, e2), (north, n2), (up, u2)):
        assert np.max(np.abs(a - b)) <= 1e-6


@pytest.mark.parametrize("site", [(0.0, 0.0, 0.0), (50.1, 4.4, 120.0), (-33.9, 151.2, 5.0),
                                  (75.0, -170.0, 2000.0), (89.5, 45.0, 300.0)])
def test_ecef_to_enu_matches_pyproj_topocentric(site):
    lat0, lon0, h0 = site
    rng = np.random.default_rng(7)
    n = 3000
    east, north, up = rng.uniform(-450e3, 450e3, n), rng.uniform(-450e3, 450e3, n), rng.uniform(-50e3, 20e3, n)
    x, y, z = geodesy.enu_to_ecef(east, north, up, lat0, lon0, h0)
    pe, pn, pu = topocentric(lat0, lon0, h0).transform(x, y, z)
    e2, n2, u2 = geodesy.ecef_to_enu(x, y, z, lat0, lon0, h0)
    for a, b in ((e2, pe), (n2, pn), (u2, pu)):
        assert np.max(np.abs(a - b)) <= 1e-6
    for a, b in ((east, pe), (north, pn), (up, pu)):
        assert np.max(np.abs(a - b)) <= 1e-6


# ----------------------------------------------------------------------------------------
# radar polar <-> geodetic

def polar_cases(rng, n):
    site_lat = rng.uniform(0.0, 75.0, n)
    site_lon = rng.uniform(-180.0, 180.0, n)
    site_h = rng.uniform(0.0, 2000.0, n)
    rng_m = rng.uniform(1e3, 450e3, n)
    az = rng.uniform(0.0, 360.0, n)
    alt = rng.uniform(0.0, 13000.0, n)
    # Azimuths next to north from both sides, the cardinal ones, and the extremes.
    k = n // 10
    az[:k] = rng.uniform(0.0, 1e-7, k)
    az[k:2 * k] = 360.0 - rng.uniform(1e-10, 1e-7, k)
    az[2 * k:2 * k + 5] = [0.0, 90.0, 180.0, 270.0, np.nextafter(360.0, 0.0)]
    site_lat[3 * k:3 * k + 4] = [0.0, 75.0, 0.0, 75.0]
    rng_m[3 * k:3 * k + 4] = [450e3, 450e3, 1e3, 1e3]
    site_h[3 * k:3 * k + 4] = [0.0, 2000.0, 2000.0, 0.0]
    alt[3 * k:3 * k + 4] = [13000.0, 0.0, 2500.0, 500.0]
    keep = np.abs(alt - site_h) < rng_m
    return tuple(v[keep] for v in (site_lat, site_lon, site_h, rng_m, az, alt))


def test_polar_geodetic_polar_round_trip():
    rng = np.random.default_rng(8)
    slat, slon, sh, r, az, alt = polar_cases(rng, 50000)
    lat, lon, h = geodesy.polar_to_geodetic(slat, slon, sh, r, az, alt)
    assert np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))
    assert np.max(np.abs(h - alt)) <= 1e-3
    r2, az2, _ = geodesy.geodetic_to_polar(slat, slon, sh, lat, lon, h)
    assert np.max(np.abs(r2 - r)) <= 1e-3
    assert np.max(np.abs(wrap180(az2 - az))) <= 1e-6
    assert np.all((az2 >= 0.0) & (az2 < 360.0))
    # Also with the exact target height (not the recomputed one).
    r3, az3, _ = geodesy.geodetic_to_polar(slat, slon, sh, lat, lon, alt)
    assert np.max(np.abs(r3 - r)) <= 1e-3
    assert np.max(np.abs(wrap180(az3 - az))) <= 1e-6


def test_polar_to_geodetic_against_pyproj_topocentric():
    """Independent: a true point's pyproj ENU gives (range, azimuth); we must find the point."""
    rng = np.random.default_rng(9)
    fwd = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    for site_lat, site_lon, site_h in [(0.0, 10.0, 0.0), (35.0, -120.0, 800.0), (52.3, 4.8, 45.0),
                                       (68.0, 20.0, 1500.0), (75.0, 100.0, 2000.0)]:
        n = 2000
        # True targets around the site, out to ~440 km along the ground, 0..13 km high.
        dist = rng.uniform(2e3, 440e3, n) / 111e3
        bearing = rng.uniform(0.0, 2.0 * np.pi, n)
        lat = site_lat + dist * np.cos(bearing)
        lon = site_lon + dist * np.sin(bearing) / np.cos(np.radians(np.clip(lat, -89, 89)))
        h = rng.uniform(0.0, 13000.0, n)
        x, y, z = fwd.transform(lon, lat, h)
        e, nn, u = topocentric(site_lat, site_lon, site_h).transform(x, y, z)
        r = np.sqrt(e * e + nn * nn + u * u)
        az = np.degrees(np.arctan2(e, nn)) % 360.0
        keep = r <= 450e3
        x, y, z, r, az, h, lat, lon = (v[keep] for v in (x, y, z, r, az, h, lat, lon))
        gx, gy, gz = geodesy.polar_to_ecef(site_lat, site_lon, site_h, r, az, h)
        miss = np.sqrt((gx - x) ** 2 + (gy - y) ** 2 + (gz - z) ** 2)
        assert np.max(miss) <= 1e-3, (site_lat, np.max(miss))
        glat, glon, gh = geodesy.polar_to_geodetic(site_lat, site_lon, site_h, r, az, h)
        assert np.max(np.abs(glat - lat)) <= 1e-8
        assert np.max(np.abs(wrap180(glon - lon))) <= 1e-8
        assert np.max(np.abs(gh - h)) <= 1e-3


def test_polar_to_geodetic_known_geometry():
    # A target due north at the site's own height cannot be in the plane: the ray bends
    # below the horizon; at 1 km the ellipsoid drop is ~ r^2 / (2 R) = 7.9 cm.
    lat, lon, h = geodesy.polar_to_geodetic(0.0, 0.0, 0.0, 1000.0, 0.0, 0.0)
    assert h == pytest.approx(0.0, abs=1e-6)
    assert lon == pytest.approx(0.0, abs=1e-12)
    assert lat > 0.0
    # Straight up is the limit: range equal to the height difference is the zenith.
    lat, lon, h = geodesy.polar_to_geodetic(45.0, 7.0, 100.0, 9900.0, 123.0, 10000.0)
    assert (lat, lon, h) == pytest.approx((45.0, 7.0, 10000.0), abs=1e-6)
    # Due east on the equator stays on the equator.
    lat, lon, h = geodesy.polar_to_geodetic(0.0, 0.0, 0.0, 300e3, 90.0, 9000.0)
    assert lat == pytest.approx(0.0, abs=1e-12)
    assert lon > 2.5 and h == pytest.approx(9000.0, abs=1e-6)


def test_polar_unreachable_height_is_nan():
    lat, lon, h = geodesy.polar_to_geodetic(
        50.0, 4.0, 100.0, np.array([1000.0, 1000.0, 1000.0, 1000.0]), 45.0,
        np.array([1100.0, 1100.0001, -900.5, 900.0]))
    assert np.isfinite(lat[0]) and np.isfinite(lat[3])
    assert np.isnan(lat[1]) and np.isnan(lon[1]) and np.isnan(h[1])
    assert np.isnan(lat[2])
    x, y, z = geodesy.polar_to_ecef(50.0, 4.0, 100.0, 500.0, 10.0, 2000.0)
    assert np.isnan(x) and np.isnan(y) and np.isnan(z)


def test_site_frames_equal_per_plot_polar_to_ecef():
    rng = np.random.default_rng(10)
    n_radars, n = 7, 20000
    slat, slon, sh = rng.uniform(0, 75, n_radars), rng.uniform(-30, 40, n_radars), rng.uniform(0, 2000, n_radars)
    idx = rng.integers(0, n_radars, n)
    r, az, alt = rng.uniform(1e3, 450e3, n), rng.uniform(0, 360, n), rng.uniform(0, 13000, n)
    r[:10] = 50.0                     # some unreachable plots: NaN in both
    frames = geodesy.SiteFrames(slat, slon, sh)
    fx, fy, fz = frames.polar_to_ecef(idx, r, az, alt)
    px, py, pz = geodesy.polar_to_ecef(slat[idx], slon[idx], sh[idx], r, az, alt)
    for a, b in ((fx, px), (fy, py), (fz, pz)):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(a)
        assert np.max(np.abs(a[ok] - b[ok])) <= 1e-6
    assert np.isnan(fx[:10]).sum() == np.sum(np.abs(alt[:10] - sh[idx[:10]]) > 50.0) > 0
    ok = ~np.isnan(fx)
    assert np.max(np.abs(geodesy.ellipsoid_height(fx[ok], fy[ok], fz[ok]) - alt[ok])) <= 1e-3


def _sphere_polar_to_geodetic(site_lat, site_lon, site_h, r, az_deg, alt, radius=6371000.0):
    """The shortcut the code must not take: elevation from a single-radius sphere."""
    rs, rt = radius + site_h, radius + alt
    sin_el = (rt * rt - rs * rs - r * r) / (2.0 * r * rs)
    cos_el = np.sqrt(1.0 - sin_el * sin_el)
    a = np.radians(az_deg)
    x, y, z = geodesy.enu_to_ecef(r * cos_el * np.sin(a), r * cos_el * np.cos(a), r * sin_el,
                                  site_lat, site_lon, site_h)
    return geodesy.ecef_to_geodetic(x, y, z)


def test_single_radius_sphere_would_misplace_plots_by_tens_of_metres():
    site = (50.0, 4.0, 100.0)
    az = np.arange(0.0, 360.0, 15.0)
    r, alt = 400e3, 10000.0
    _, _, h_sphere = _sphere_polar_to_geodetic(*site, r, az, alt)
    err = h_sphere - alt
    # The sphere is tens of metres off in height, and by an amount that depends on azimuth.
    assert np.max(np.abs(err)) > 10.0
    assert np.max(err) - np.min(err) > 10.0
    # The code's plots are at the height asked for, to a millimetre, in every azimuth...
    lat, lon, h = geodesy.polar_to_geodetic(*site, r, az, alt)
    assert np.max(np.abs(h - alt)) <= 1e-3
    # ...and at the slant range asked for.
    r2, az2, _ = geodesy.geodetic_to_polar(*site, lat, lon, h)
    assert np.max(np.abs(r2 - r)) <= 1e-3
    assert np.max(np.abs(wrap180(az2 - az))) <= 1e-6


def _random_plots(seed, n_radars, n):
    """Random sites (SiteFrames) and n plots of them: (frames, idx, range_m, azimuth_deg, alt_m)."""
    rng = np.random.default_rng(seed)
    frames = geodesy.SiteFrames(rng.uniform(0, 75, n_radars), rng.uniform(-30, 40, n_radars),
                                rng.uniform(0, 2000, n_radars))
    idx = rng.integers(0, n_radars, n)
    return frames, idx, rng.uniform(1e3, 450e3, n), rng.uniform(0, 360, n), rng.uniform(0, 13000, n)


def test_site_frames_same_bits_in_any_plot_order_and_for_scalars():
    """The per-site fast path (sorted, unsorted, one site) and the generic path give the same bits."""
    frames, idx, r, az, alt = _random_plots(11, 5, 3000)
    order = np.argsort(idx, kind="stable")
    shuffled = frames.polar_to_ecef(idx, r, az, alt, relative=True)
    in_order = frames.polar_to_ecef(idx[order], r[order], az[order], alt[order], relative=True)
    generic = frames._solve(idx, r, az, alt, 2, True)
    for a, b, c in zip(shuffled, in_order, generic):
        np.testing.assert_array_equal(a[order], b)
        np.testing.assert_array_equal(a, c)
    k = 3
    one = frames.polar_to_ecef(np.full(50, k), r[:50], az[:50], alt[:50])
    for i in (0, 17, 49):
        xyz = frames.polar_to_ecef(k, r[i], az[i], alt[i])
        assert all(np.ndim(v) == 0 for v in xyz)
        assert [float(v) for v in xyz] == [float(v[i]) for v in one]
    assert np.ndim(geodesy.ellipsoid_height(6378137.0, 0.0, 0.0)) == 0
    assert abs(geodesy.ellipsoid_height(6378137.0 + 1234.5, 0.0, 0.0) - 1234.5) < 1e-9


def test_half_angle_sin_cos_match_numpy():
    a = np.concatenate([np.random.default_rng(12).uniform(-720.0, 720.0, 20000),
                        np.arange(-360.0, 361.0, 45.0)]) * np.pi / 180.0
    s, c = geodesy.sin_cos(a)
    assert np.max(np.abs(s - np.sin(a))) < 1e-15 and np.max(np.abs(c - np.cos(a))) < 1e-15
    assert np.max(np.abs(s * s + c * c - 1.0)) < 1e-15


def test_site_order_is_the_stable_sort_by_site_that_polar_to_ecef_makes():
    """A caller that sorts its plots once by site_order (a solver's groups) gets the same bits."""
    frames, idx, r, az, alt = _random_plots(12, 7, 2000)
    order = frames.site_order(idx)
    assert np.all(np.diff(idx[order]) >= 0)
    assert np.all(np.diff(order[idx[order] == 3]) > 0)          # stable: each site's plots keep their order
    for it in (1, 2):
        inside = frames.polar_to_ecef(idx, r, az, alt, iterations=it)
        presorted = frames.polar_to_ecef(idx[order], r[order], az[order], alt[order], iterations=it)
        for a, b in zip(inside, presorted):
            np.testing.assert_array_equal(a[order], b)


def test_geodetic_frame_matches_the_geodetic_and_enu_forms():
    """geodetic_frame (algebraic sines and cosines) against ecef_to_geodetic + enu_basis, pole to pole."""
    rng = np.random.default_rng(8)
    lat = np.r_[rng.uniform(-89.9, 89.9, 5000), 0.0, 45.0, -60.0]
    lon = np.r_[rng.uniform(-180.0, 180.0, 5000), 0.0, 179.9, -90.0]
    h = np.r_[rng.uniform(-500.0, 15000.0, 5000), 0.0, 10000.0, 300.0]
    x, y, z = geodesy.geodetic_to_ecef(lat, lon, h)
    got_lat, got_lon, got_h, basis = geodesy.geodetic_frame(x, y, z)
    ref_lat, ref_lon, ref_h = geodesy.ecef_to_geodetic(x, y, z)
    np.testing.assert_allclose(got_lat, ref_lat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_lon, ref_lon, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_h, ref_h, rtol=0, atol=1e-7)
    np.testing.assert_allclose(got_lat, lat, rtol=0, atol=1e-10)       # and the truth
    np.testing.assert_allclose(got_h, h, rtol=0, atol=1e-6)
    for k, ref in enumerate(geodesy.enu_basis(ref_lat, ref_lon)):
        np.testing.assert_allclose(basis[:, k, :], ref, rtol=0, atol=1e-14)
