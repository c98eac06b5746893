-- Produces: (status, n_iterations, converged, n_fragments_used, n_plots, time_from, time_to)
-- of run $run_id (time_from/time_to: its window, NULL where unbounded).
SELECT status, n_iterations, converged, n_fragments_used, n_plots, time_from, time_to
FROM runs WHERE run_id = $run_id;
