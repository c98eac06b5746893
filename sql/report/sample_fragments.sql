-- Produces: candidate fragments for the before/after figure: used fragments of
-- run $run_id, those seen by the most radars first, then the longest, at most
-- $limit of them (the report then picks a few far apart).
SELECT fragment_id, aircraft_id, start_time, end_time,
       centre_lat_deg, centre_lon_deg, centre_h_m, heading_deg, n_radars_used, n_plots, length_m
FROM fragment
WHERE run_id = $run_id AND used
ORDER BY n_radars_used DESC, n_plots DESC, length_m DESC, fragment_id
LIMIT $limit;
