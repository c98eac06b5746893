-- Produces: (run_id, pid) of every run still marked running, to tell a live
-- run (refuse to start another) from one whose process died (incomplete).
SELECT run_id, pid FROM runs WHERE status = 'running' ORDER BY run_id;
