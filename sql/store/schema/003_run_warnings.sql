-- Produces: schema version 3.
-- runs.warnings: JSON array of texts, what the run did otherwise than asked
--   (e.g. "--time-reference R03: not estimable, offsets average zero instead").
-- run_iterations.groups_not_finite: (fragment, radar) groups left out of a
--   solver step because their model was not finite there (e.g. a corrected
--   slant range below the height difference); damped_steps: trial steps the
--   solver rejected and damped (Levenberg-Marquardt).
ALTER TABLE runs ADD COLUMN warnings VARCHAR;
ALTER TABLE run_iterations ADD COLUMN groups_not_finite BIGINT;
ALTER TABLE run_iterations ADD COLUMN damped_steps BIGINT;
-- latest_run is SELECT * FROM runs: recreated so that it shows the new column.
CREATE OR REPLACE VIEW latest_run AS
    SELECT * FROM runs WHERE status = 'success' ORDER BY run_id DESC LIMIT 1;
