-- Produces: (status, n_iterations, converged, n_fragments_used, n_plots) of run $run_id.
SELECT status, n_iterations, converged, n_fragments_used, n_plots FROM runs WHERE run_id = $run_id;
