-- Produces: each radar's biases and clock offset run by run (successful runs,
-- oldest first, grouped by radar), from the view radar_bias_history, with the
-- change since the radar's previous run; $radar NULL means all radars.
SELECT run_id,
       date_trunc('second', started_at)  AS started_at,
       time_from, time_to, radar_id, estimable,
       round(azimuth_bias_deg, 5)        AS azimuth_bias_deg,
       round(azimuth_bias_sigma_deg, 5)  AS azimuth_bias_sigma_deg,
       round(azimuth_bias_deg - lag(azimuth_bias_deg) OVER w, 5) AS azimuth_change_deg,
       round(range_bias_m, 2)            AS range_bias_m,
       round(range_bias_sigma_m, 2)      AS range_bias_sigma_m,
       round(range_bias_m - lag(range_bias_m) OVER w, 2)         AS range_change_m,
       round(time_offset_s, 4)           AS time_offset_s,
       round(time_offset_sigma_s, 4)     AS time_offset_sigma_s,
       round(time_offset_s - lag(time_offset_s) OVER w, 4)       AS time_offset_change_s
FROM radar_bias_history
WHERE $radar IS NULL OR radar_id = $radar
WINDOW w AS (PARTITION BY radar_id ORDER BY run_id)
ORDER BY radar_id, run_id;
