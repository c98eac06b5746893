-- Produces: run $run_id's final status, message, summary counts and warnings
-- (JSON array of texts, NULL when none).
UPDATE runs
SET finished_at = $finished_at, status = $status, message = $message,
    n_plots = $n_plots, n_fragments = $n_fragments, n_fragments_used = $n_fragments_used,
    n_iterations = $n_iterations, converged = $converged, warnings = $warnings
WHERE run_id = $run_id;
