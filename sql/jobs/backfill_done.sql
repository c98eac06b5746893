-- Produces: the run_id of the latest successful backfill run of the day
-- [$time_from, $time_to) done with these settings on these input files
-- (NULL when there is none: the day is still to do).
SELECT max(run_id)
FROM runs
WHERE status = 'success' AND workflow = $workflow
  AND time_from = $time_from AND time_to = $time_to
  AND settings_json = $settings_json AND input_files_json = $input_files_json;
