-- Produces: the iterations of run $run_id in order: cost, residual RMS (m),
-- largest azimuth (deg) and range (m) increments, fragments and
-- fragment-radar groups used.
SELECT iteration, cost, residual_rms_m, max_azimuth_step_deg, max_range_step_m,
       fragments_used, fragment_radars_used
FROM run_iterations
WHERE run_id = $run_id
ORDER BY iteration;
