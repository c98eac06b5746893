-- Produces: the temp macro pressure_height_m(pressure_altitude_ft, qnh_hpa,
-- isa_deviation_k, geoid_offset_m): the WGS84 ellipsoidal height (m) of an
-- aircraft reporting that pressure altitude in a uniform atmosphere, exactly
-- pipeline.estimate.atmosphere.pressure_altitude_to_height_m (ICAO Doc 7488:
-- ISA pressure of the pressure level, its geopotential height with QNH and
-- dT, tropopause at 11 km geopotential, geometric height with r0 = 6356766 m,
-- plus the geoid offset).  Constants: T0 288.15 K, L 0.0065 K/m,
-- g0/(R L) = 9.80665 / (287.05287 * 0.0065), p11 = 226.32 hPa (derived), R
-- 287.05287 J/(kg K).  A test holds it equal to the Python to 1e-6 m.
CREATE OR REPLACE TEMP MACRO isa_pressure_hpa(ft) AS
    CASE WHEN ft * 0.3048 <= 11000.0
         THEN 1013.25 * pow(1.0 - 0.0065 * ft * 0.3048 / 288.15, 9.80665 / (287.05287 * 0.0065))
         ELSE 1013.25 * pow(216.65 / 288.15, 9.80665 / (287.05287 * 0.0065))
              * exp(-9.80665 * (ft * 0.3048 - 11000.0) / (287.05287 * 216.65)) END;
CREATE OR REPLACE TEMP MACRO level_geopotential_m(p, qnh, t_sea) AS
    CASE WHEN p >= qnh * pow(1.0 - 0.0065 * 11000.0 / t_sea, 9.80665 / (287.05287 * 0.0065))
         THEN t_sea / 0.0065 * (1.0 - pow(p / qnh, 287.05287 * 0.0065 / 9.80665))
         ELSE 11000.0 + 287.05287 * (t_sea - 0.0065 * 11000.0) / 9.80665
              * ln(qnh * pow(1.0 - 0.0065 * 11000.0 / t_sea, 9.80665 / (287.05287 * 0.0065)) / p) END;
CREATE OR REPLACE TEMP MACRO pressure_height_m(ft, qnh_hpa, isa_deviation_k, geoid_offset_m) AS
    6356766.0 * level_geopotential_m(isa_pressure_hpa(ft), qnh_hpa, 288.15 + isa_deviation_k)
    / (6356766.0 - level_geopotential_m(isa_pressure_hpa(ft), qnh_hpa, 288.15 + isa_deviation_k))
    + geoid_offset_m;
-- The run's height of a plot: its geometric height when given, else the height
-- model's.  With (site, range_m, azimuth_deg, time_s), where its radar saw it
-- (gradients and rates): site is the radar's row of the temp table
-- height_model_sites (estimate/heights/sites, joined by radar_id; NULL: the
-- model at its reference point and time), range_m the slant range (m),
-- azimuth_deg as measured, time_s s since 1970.  The slant range along the
-- measured azimuth stands for the ground offset: a few km off at most, ample
-- for a gradient's argument (pipeline.estimate.heights; polar_fields is the
-- Python twin).  With two arguments: at the model's reference point and
-- time (height_model_params).  On the run's connection this temp macro takes
-- the place of the store's provisional plot_height_m (FL x 100 ft as height).
CREATE OR REPLACE TEMP MACRO plot_height_m(altitude_m, pressure_altitude_ft) AS
    coalesce(altitude_m, pressure_height_m(CAST(pressure_altitude_ft AS DOUBLE),
                                           (SELECT qnh_hpa FROM height_model_params),
                                           (SELECT isa_deviation_k FROM height_model_params),
                                           (SELECT geoid_offset_m FROM height_model_params))),
    (altitude_m, pressure_altitude_ft, site, range_m, azimuth_deg, time_s) AS
    coalesce(altitude_m, pressure_height_m(
        CAST(pressure_altitude_ft AS DOUBLE),
        coalesce(site.qnh_hpa + site.qnh_per_x * range_m * sin(radians(azimuth_deg))
                 + site.qnh_per_y * range_m * cos(radians(azimuth_deg))
                 + site.qnh_rate_hpa_per_s * (time_s - site.ref_time_s),
                 (SELECT qnh_hpa FROM height_model_params)),
        coalesce(site.isa_deviation_k + site.isa_per_x * range_m * sin(radians(azimuth_deg))
                 + site.isa_per_y * range_m * cos(radians(azimuth_deg))
                 + site.isa_deviation_rate_k_per_s * (time_s - site.ref_time_s),
                 (SELECT isa_deviation_k FROM height_model_params)),
        (SELECT geoid_offset_m FROM height_model_params)));
-- The radars' rows of the temp table height_model_sites (estimate/heights/sites),
-- as the plot query reads them (the store's own form, schema 9, is empty).
CREATE OR REPLACE TEMP MACRO height_model_sites_of() AS TABLE SELECT * FROM height_model_sites;
