-- Produces: one row for run $run_id: the time span its fragments cover
-- (first fragment start, last fragment end) and the number of stored plots
-- inside the run's window [time_from, time_to) (NULL bounds: unbounded).
SELECT (SELECT min(start_time) FROM fragment WHERE run_id = $run_id) AS first_time,
       (SELECT max(end_time)   FROM fragment WHERE run_id = $run_id) AS last_time,
       (SELECT count(*) FROM plots p, runs r
         WHERE r.run_id = $run_id
           AND (r.time_from IS NULL OR p.time >= r.time_from)
           AND (r.time_to   IS NULL OR p.time <  r.time_to))    AS plots_in_window;
