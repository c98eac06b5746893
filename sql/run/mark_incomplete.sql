-- Produces: run $run_id marked incomplete: its process ended (killed?) before
-- the run wrote its results.
UPDATE runs
SET status = 'incomplete',
    message = 'the process ended before the run finished (killed?)'
WHERE run_id = $run_id;
