-- Produces: run $run_id's final status, message and summary counts.
UPDATE runs
SET finished_at = $finished_at, status = $status, message = $message,
    n_plots = $n_plots, n_fragments = $n_fragments, n_fragments_used = $n_fragments_used,
    n_iterations = $n_iterations, converged = $converged
WHERE run_id = $run_id;
