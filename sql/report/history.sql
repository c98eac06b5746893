-- Produces: each radar's biases and clock offset in every successful run up to
-- and including run $run_id (view radar_bias_history), by radar then run.
SELECT run_id, started_at, time_from, time_to, radar_id, estimable,
       azimuth_bias_deg, azimuth_bias_sigma_deg, range_bias_m, range_bias_sigma_m,
       time_offset_s, time_offset_sigma_s
FROM radar_bias_history
WHERE run_id <= $run_id
ORDER BY radar_id, run_id;
