-- Produces: the run's biases and clock offsets, one row per radar, rounded
-- for the terminal (radalign run prints it).
SELECT b.radar_id, b.estimable,
       round(b.azimuth_bias_deg, 5)       AS azimuth_bias_deg,
       round(b.azimuth_bias_sigma_deg, 5) AS az_sigma_deg,
       round(b.range_bias_m, 2)           AS range_bias_m,
       round(b.range_bias_sigma_m, 2)     AS range_sigma_m,
       round(t.time_offset_s, 4)          AS time_offset_s,
       round(t.time_offset_sigma_s, 4)    AS time_sigma_s,
       b.n_fragments, b.reason
FROM radar_bias b
LEFT JOIN radar_time_offset t USING (run_id, radar_id)
WHERE b.run_id = $run_id
ORDER BY b.radar_id;
