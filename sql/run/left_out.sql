-- Produces: one row: the stored plots of run $run_id's time window that no
-- fragment uses by their kind: CAT048 test, simulated and field-monitor (RAB)
-- targets (I048/020), and plots that are not associable (no Mode S address,
-- e.g. PSR-only).
SELECT count(*) FILTER (WHERE contains(p.report_type, '[test]'))          AS n_test,
       count(*) FILTER (WHERE contains(p.report_type, '[simulated]'))     AS n_simulated,
       count(*) FILTER (WHERE contains(p.report_type, '[field monitor]')) AS n_field_monitor,
       count(*) FILTER (WHERE NOT p.associable)                           AS n_not_associable
FROM plots p, runs r
WHERE r.run_id = $run_id
  AND (r.time_from IS NULL OR p.time >= r.time_from)
  AND (r.time_to IS NULL OR p.time < r.time_to)
  AND (NOT p.associable OR p.report_type LIKE '%[%');
