-- Produces: the number of stored plots in the run's time window [$t_from, $t_to).
SELECT count(*) FROM plots WHERE time >= $t_from AND time < $t_to;
