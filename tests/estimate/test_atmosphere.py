"""ISA pressure altitude, the real-atmosphere height of a pressure level, the height model."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.estimate import atmosphere as atm
from pipeline.estimate.heights import HeightModel, plot_heights_m

FT = atm.FT_M

# ICAO Doc 7488 / ISA table: pressure altitude (ft) -> pressure (hPa), 4 digits as printed.
ISA_TABLE = [(0, 1013.25), (5000, 843.1), (10000, 696.8), (18000, 506.0), (20000, 465.6),
             (30000, 300.9), (35000, 238.4), (36089, 226.3), (39000, 196.8), (40000, 187.5),
             (45000, 147.5)]


@pytest.mark.parametrize("ft, hpa", ISA_TABLE)
def test_isa_pressure_matches_the_table(ft, hpa):
    assert atm.isa_pressure_hpa(ft) == pytest.approx(hpa, abs=0.06)


def test_isa_constants():
    assert atm.EXPONENT == pytest.approx(5.2559, abs=1e-4)
    assert atm.T_TROPOPAUSE_K == pytest.approx(216.65, abs=1e-9)
    assert atm.P_TROPOPAUSE_HPA == pytest.approx(226.32, abs=0.005)


def test_isa_round_trip_through_the_tropopause():
    ft = np.linspace(-1000.0, 50000.0, 2001)
    back = atm.isa_pressure_altitude_ft(atm.isa_pressure_hpa(ft))
    assert np.max(np.abs(back - ft)) < 1e-7
    # Continuous at the tropopause: both branches meet.
    h11 = atm.TROPOPAUSE_M / FT
    assert atm.isa_pressure_hpa(h11 - 1e-6) == pytest.approx(atm.isa_pressure_hpa(h11 + 1e-6), abs=1e-6)


def test_standard_day_height_is_pressure_altitude_plus_geopotential_correction():
    ft = np.array([0.0, 10000.0, 35000.0, 41000.0])
    h = atm.pressure_altitude_to_height_m(ft)
    hp = ft * FT
    expected = atm.EARTH_RADIUS_ISA_M * hp / (atm.EARTH_RADIUS_ISA_M - hp)
    np.testing.assert_allclose(h, expected, atol=1e-6)
    assert h[2] - hp[2] == pytest.approx(17.9, abs=0.2)       # geometric vs geopotential at FL350


def test_warm_day_lifts_fl350_by_350_to_450_m():
    lift = atm.pressure_altitude_to_height_m(35000.0, isa_deviation_k=10.0) - 35000.0 * FT
    assert 350.0 < lift < 450.0
    # Below its tropopause, with QNH standard, the geopotential height scales with (T0 + dT) / T0
    # (FL350 lies just above the warm day's tropopause, 11 km geopotential).
    z = atm.geopotential_height_m(atm.isa_pressure_hpa(30000.0), atm.P0_HPA, 10.0)
    assert z == pytest.approx(30000.0 * FT * (atm.T0_K + 10.0) / atm.T0_K, abs=1e-6)


def test_high_qnh_raises_low_levels_by_the_hydrostatic_scale_height():
    dz = atm.pressure_altitude_to_height_m(0.0, qnh_hpa=1023.0) - atm.pressure_altitude_to_height_m(0.0)
    # dz = R T0 / g0 * ln(1023 / 1013.25) = 8434.5 m * 0.00958 = 80.8 m (the "27 ft per hPa" rule: 81 m).
    assert dz == pytest.approx(atm.R_AIR * atm.T0_K / atm.G0_MS2 * np.log(1023.0 / 1013.25), abs=0.1)
    assert 78.0 < dz < 84.0
    # Colder air higher up: the same QNH shift lifts FL100 less.
    dz10 = atm.pressure_altitude_to_height_m(10000.0, qnh_hpa=1023.0) - atm.pressure_altitude_to_height_m(10000.0)
    assert 70.0 < dz10 < dz


def test_height_to_pressure_altitude_round_trip():
    ft = np.linspace(0.0, 45000.0, 500)
    for qnh, dt_k, geoid in ((1013.25, 0.0, 0.0), (1030.0, 15.0, 20.0), (990.0, -12.0, -30.0)):
        h = atm.pressure_altitude_to_height_m(ft, qnh, dt_k, geoid)
        back = atm.height_to_pressure_altitude_ft(h, qnh, dt_k, geoid)
        assert np.max(np.abs(back - ft)) < 1e-6


def test_geoid_offset_adds():
    assert (atm.pressure_altitude_to_height_m(20000.0, geoid_offset_m=15.0)
            - atm.pressure_altitude_to_height_m(20000.0)) == pytest.approx(15.0, abs=1e-9)


def test_height_model_gradients_and_rate():
    m = HeightModel(qnh_hpa=1013.25, isa_deviation_k=5.0, qnh_gradient_east_hpa_per_100km=2.0,
                    isa_deviation_rate_k_per_h=1.0, ref_lat_deg=55.0, ref_lon_deg=37.0, ref_time_s=0.0)
    # 100 km east (along the parallel, nearly) at t = 0 and at the reference point after 1 h.
    lon_100km = 37.0 + np.degrees(100e3 / (6394e3 * np.cos(np.radians(55.0))))
    qnh, dt_k = m.fields_at(np.array([55.0, 55.0]), np.array([lon_100km, 37.0]), np.array([0.0, 3600.0]))
    assert qnh[0] == pytest.approx(1015.25, abs=0.01) and qnh[1] == pytest.approx(1013.25, abs=1e-9)
    assert dt_k[0] == pytest.approx(5.0, abs=1e-9) and dt_k[1] == pytest.approx(6.0, abs=1e-9)
    h = m.height_m(np.array([30000.0, 30000.0]), np.array([55.0, 55.0]), np.array([lon_100km, 37.0]),
                   np.array([0.0, 3600.0]))
    assert h[0] == pytest.approx(atm.pressure_altitude_to_height_m(30000.0, qnh[0], 5.0), abs=1e-6)
    back = m.pressure_altitude_ft(h, np.array([55.0, 55.0]), np.array([lon_100km, 37.0]),
                                  np.array([0.0, 3600.0]))
    np.testing.assert_allclose(back, 30000.0, atol=1e-6)


def test_plot_heights_bypass_given_geometric_heights():
    m = HeightModel(isa_deviation_k=10.0)
    alt = np.array([5000.0, np.nan, 7000.0])
    out = plot_heights_m(m, alt, np.array([0.0, 35000.0, 0.0]))
    assert out[0] == 5000.0 and out[2] == 7000.0
    assert out[1] == pytest.approx(atm.pressure_altitude_to_height_m(35000.0, isa_deviation_k=10.0))


def test_sql_macro_equals_the_python():
    import duckdb
    from pipeline.estimate.heights import register_sql
    con = duckdb.connect()
    register_sql(con)
    ft = np.linspace(-1000.0, 47000.0, 97)
    for qnh, dt_k, geoid in ((1013.25, 0.0, 0.0), (1031.0, 14.0, 22.0), (985.0, -15.0, -8.0)):
        got = np.array([r[0] for r in con.execute(
            "SELECT pressure_height_m(ft, ?, ?, ?) FROM unnest(?::DOUBLE[]) t(ft)",
            [qnh, dt_k, geoid, ft.tolist()]).fetchall()])
        np.testing.assert_allclose(got, atm.pressure_altitude_to_height_m(ft, qnh, dt_k, geoid), atol=1e-6)


def test_run_macro_replaces_the_stores_provisional_height(tmp_path):
    import duckdb
    from pipeline.estimate.heights import register_sql
    db = tmp_path / "s.duckdb"
    con = duckdb.connect(str(db))
    con.execute("CREATE TABLE plots AS SELECT * FROM (VALUES (NULL::DOUBLE, 35000.0), (5000.0, 10000.0)) "
                "t(altitude_m, pressure_altitude_ft)")
    # The store's provisional macro (schema 2): FL x 100 ft taken as height.
    con.execute("CREATE MACRO plot_height_m(altitude_m, pressure_altitude_ft) AS "
                "coalesce(altitude_m, pressure_altitude_ft * 0.3048)")
    con.close()
    con = duckdb.connect(str(db), read_only=True)
    register_sql(con, HeightModel(qnh_hpa=1023.0, isa_deviation_k=10.0, geoid_offset_m=15.0))
    got = [r[0] for r in con.execute("SELECT plot_height_m(altitude_m, pressure_altitude_ft) FROM plots").fetchall()]
    assert got[0] == pytest.approx(atm.pressure_altitude_to_height_m(35000.0, 1023.0, 10.0, 15.0), abs=1e-6)
    assert got[1] == 5000.0                                   # a geometric height bypasses the model
    with pytest.raises(ValueError):
        register_sql(con, HeightModel(qnh_rate_hpa_per_h=1.0))
