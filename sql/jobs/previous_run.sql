-- Produces: the successful run before $run_id (NULL when there is none): the
-- run whose results the alert checks compare with.
SELECT max(run_id) AS previous_run_id
FROM runs
WHERE status = 'success' AND run_id < $run_id;
