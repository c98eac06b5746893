-- Produces: one row: the stored plots of a run's time window [$t_from, $t_to)
-- (NULL: unbounded) that no fragment uses by their kind: CAT048 test, simulated
-- and field-monitor (RAB) targets (I048/020), and plots that are not associable
-- (no Mode S address, e.g. PSR-only).  Two scans, each with a filter on one
-- column and the window as constants: DuckDB pushes them into the scan, where
-- its row groups' statistics skip what holds none (24 h: 0.09 -> 0.005 CPU s).
SELECT count(*) FILTER (WHERE contains(p.report_type, '[test]'))          AS n_test,
       count(*) FILTER (WHERE contains(p.report_type, '[simulated]'))     AS n_simulated,
       count(*) FILTER (WHERE contains(p.report_type, '[field monitor]')) AS n_field_monitor,
       (SELECT count(*) FROM plots q
        WHERE NOT q.associable
          AND ($t_from IS NULL OR q.time >= $t_from)
          AND ($t_to IS NULL OR q.time < $t_to))                          AS n_not_associable
FROM plots p
WHERE contains(p.report_type, '[')
  AND ($t_from IS NULL OR p.time >= $t_from)
  AND ($t_to IS NULL OR p.time < $t_to);
