-- Produces: the temp table height_model_sites, one row per radar of the run:
-- the height model's fields where the radar sees a plot at x = r sin(az),
-- y = r cos(az) (m, its own east/north axes) and time t (s since 1970) are
--   QNH = qnh_hpa + qnh_per_x x + qnh_per_y y + qnh_rate_hpa_per_s (t - ref_time_s)
--   dT  = isa_deviation_k + isa_per_x x + isa_per_y y + isa_deviation_rate_k_per_s (t - ref_time_s)
-- with qnh_hpa / isa_deviation_k here the model's value at the radar's site
-- and reference time (hPa, K; the per_x/per_y gradients hPa/m, K/m; from
-- pipeline.estimate.heights.site_terms), and geoid_offset_m (m).  The plot
-- query joins it by radar_id (estimate/align/plots, through the temp table
-- macro height_model_sites_of) and passes the row to the temp macro
-- plot_height_m.  Empty when the run has no network yet.
CREATE OR REPLACE TEMP TABLE height_model_sites AS
SELECT unnest(CAST($radar_ids AS VARCHAR[])) AS radar_id,
       unnest(CAST($qnh_hpa AS DOUBLE[])) AS qnh_hpa,
       unnest(CAST($qnh_per_x AS DOUBLE[])) AS qnh_per_x,
       unnest(CAST($qnh_per_y AS DOUBLE[])) AS qnh_per_y,
       unnest(CAST($isa_deviation_k AS DOUBLE[])) AS isa_deviation_k,
       unnest(CAST($isa_per_x AS DOUBLE[])) AS isa_per_x,
       unnest(CAST($isa_per_y AS DOUBLE[])) AS isa_per_y,
       CAST($qnh_rate_hpa_per_s AS DOUBLE) AS qnh_rate_hpa_per_s,
       CAST($isa_deviation_rate_k_per_s AS DOUBLE) AS isa_deviation_rate_k_per_s,
       CAST($ref_time_s AS DOUBLE) AS ref_time_s,
       CAST($geoid_offset_m AS DOUBLE) AS geoid_offset_m;
