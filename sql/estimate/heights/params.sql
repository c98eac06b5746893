-- Produces: the temp table height_model_params, one row: the height model of
-- the run at its reference point and time (qnh_hpa hPa, isa_deviation_k K,
-- geoid_offset_m m), which the temp macro plot_height_m
-- (estimate/heights/macro) places plots with where their radar has no row in
-- height_model_sites (estimate/heights/sites) and in its two-argument form.
CREATE OR REPLACE TEMP TABLE height_model_params AS
SELECT CAST($qnh_hpa AS DOUBLE) AS qnh_hpa, CAST($isa_deviation_k AS DOUBLE) AS isa_deviation_k,
       CAST($geoid_offset_m AS DOUBLE) AS geoid_offset_m;
