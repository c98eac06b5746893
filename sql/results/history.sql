-- Produces: each radar's biases and clock offset run by run (successful runs,
-- oldest first), from the view radar_bias_history; $radar NULL means all radars.
SELECT run_id, started_at, time_from, time_to, radar_id, estimable,
       round(azimuth_bias_deg, 5)       AS azimuth_bias_deg,
       round(azimuth_bias_sigma_deg, 5) AS azimuth_bias_sigma_deg,
       round(range_bias_m, 2)           AS range_bias_m,
       round(range_bias_sigma_m, 2)     AS range_bias_sigma_m,
       round(time_offset_s, 4)          AS time_offset_s,
       round(time_offset_sigma_s, 4)    AS time_offset_sigma_s
FROM radar_bias_history
WHERE $radar IS NULL OR radar_id = $radar
ORDER BY radar_id, run_id;
