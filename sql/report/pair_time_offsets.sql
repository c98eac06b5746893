-- Produces: run $run_id's clock offsets of radar pairs (radar_a relative to
-- radar_b, seconds, with standard error, plots and fragments compared).
SELECT radar_a, radar_b, time_offset_s, time_offset_sigma_s, n_plots, n_fragments
FROM pair_time_offset
WHERE run_id = $run_id
ORDER BY radar_a, radar_b;
