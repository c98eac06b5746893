-- Produces: run $run_id finished with $status and $message if it is still
-- running (a day whose results were committed before the backfill stopped
-- keeps its success).
UPDATE runs
SET finished_at = $finished_at, status = $status, message = $message
WHERE run_id = $run_id AND status = 'running';
