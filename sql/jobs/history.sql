-- Produces: each radar's biases and clock offset run by run (successful runs,
-- oldest first, grouped by radar), from the view radar_bias_history, with the
-- change since the radar's previous run; $radar NULL means all radars.
-- time_offset_change_s is gauge-free: the radar's change minus the median change
-- of the radars with a clock offset in both runs (radars alone fix only
-- differences; with the mean-zero gauge one radar dropping out would shift
-- every other radar's offset).
WITH h AS (
    SELECT *, lag(run_id) OVER w AS previous_run_id,
           time_offset_s - lag(time_offset_s) OVER w AS raw_time_change_s
    FROM radar_bias_history
    WINDOW w AS (PARTITION BY radar_id ORDER BY run_id)
),
g AS (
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
       round(raw_time_change_s - median(raw_time_change_s) OVER (PARTITION BY run_id, previous_run_id), 4)
                                         AS time_offset_change_s
FROM h
WINDOW w AS (PARTITION BY radar_id ORDER BY run_id)
)
-- Filtered after the window functions, so that the mean change is over all radars.
SELECT * FROM g
WHERE $radar IS NULL OR radar_id = $radar
ORDER BY radar_id, run_id;
