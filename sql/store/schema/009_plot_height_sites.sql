-- Produces: schema version 9.  The store's provisional forms of what a run's
-- height model defines on its own connection (sql/estimate/heights/), so that
-- the plot query of the alignment (sql/estimate/align/plots.sql) also runs on
-- a store alone:
--   macro plot_height_m(altitude_m, pressure_altitude_ft, site, range_m,
--     azimuth_deg, time_s): as the two-argument form of schema 2 (a pressure
--     altitude taken as the ISA height, 1 ft = 0.3048 m); the run's temp macro
--     places the plot where its radar saw it (gradients and rates);
--   table macro height_model_sites_of(): the radars' terms of the height
--     model, one row per radar (radar_id, qnh_hpa, qnh_per_x, qnh_per_y,
--     isa_deviation_k, isa_per_x, isa_per_y, qnh_rate_hpa_per_s,
--     isa_deviation_rate_k_per_s, ref_time_s, geoid_offset_m); empty here,
--     the run's temp table macro reads its temp table height_model_sites.
CREATE OR REPLACE MACRO plot_height_m(altitude_m, pressure_altitude_ft) AS
    coalesce(altitude_m, CAST(pressure_altitude_ft AS DOUBLE) * 0.3048),
    (altitude_m, pressure_altitude_ft, site, range_m, azimuth_deg, time_s) AS
    coalesce(altitude_m, CAST(pressure_altitude_ft AS DOUBLE) * 0.3048);
CREATE OR REPLACE MACRO height_model_sites_of() AS TABLE
    SELECT NULL::VARCHAR AS radar_id, NULL::DOUBLE AS qnh_hpa, NULL::DOUBLE AS qnh_per_x,
           NULL::DOUBLE AS qnh_per_y, NULL::DOUBLE AS isa_deviation_k, NULL::DOUBLE AS isa_per_x,
           NULL::DOUBLE AS isa_per_y, NULL::DOUBLE AS qnh_rate_hpa_per_s,
           NULL::DOUBLE AS isa_deviation_rate_k_per_s, NULL::DOUBLE AS ref_time_s, NULL::DOUBLE AS geoid_offset_m
    WHERE false;
