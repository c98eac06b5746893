-- Produces: the row of a new run, status running, with its settings, the
-- input files it was given, the process that runs it and its reference
-- ('network' or 'adsb', the setting `reference`).
INSERT INTO runs (run_id, started_at, status, time_from, time_to, workflow, settings_json,
                  input_files_json, pid, reference)
VALUES ($run_id, $started_at, 'running', $time_from, $time_to, $workflow, $settings_json,
        $input_files_json, $pid, $reference);
