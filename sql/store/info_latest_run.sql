-- Produces: the newest run of any status (NULL row when there is none), and
-- the newest successful run's id, for `radalign info`.
SELECT r.run_id, r.status, r.started_at, r.finished_at, r.message,
       (SELECT max(run_id) FROM runs WHERE status = 'success') AS latest_successful_run_id
FROM (SELECT 1) AS one
LEFT JOIN (SELECT * FROM runs ORDER BY run_id DESC LIMIT 1) AS r ON true;
