-- Produces: the centre (lat, lon) of every fragment of run $run_id that has
-- one, and whether the solver used it.
SELECT fragment_id, centre_lat_deg, centre_lon_deg, used
FROM fragment
WHERE run_id = $run_id AND centre_lat_deg IS NOT NULL AND centre_lon_deg IS NOT NULL
ORDER BY fragment_id;
