-- Produces: the one row of `runs` for run $run_id (status, times, window,
-- counts, convergence, workflow, settings_json, input_files_json, message,
-- warnings: a JSON array of texts or NULL).
SELECT run_id, started_at, finished_at, status, message, time_from, time_to,
       n_plots, n_fragments, n_fragments_used, n_iterations, converged,
       workflow, settings_json, input_files_json, warnings
FROM runs
WHERE run_id = $run_id;
