-- Produces: what estimate/align/plots.sql produces (gid, range_m, azimuth_deg,
-- height_m, time_s of the plots of the groups in frag_groups), for a slice in
-- which every associable plot has altitude_m (estimate/align/slice_kinds.sql
-- answers pressure false).  There plot_height_m's answer, the height that
-- places a plot, is altitude_m itself (plots.sql's guard reads it the same
-- way), so it is read as stored: no height-model sites joined and no CASE per
-- row (a quarter of the query's CPU).  The choice between the two is
-- pipeline.estimate.align_plots._plots_sql's.
SELECT g.gid, p.range_m, p.azimuth_deg, p.altitude_m AS height_m, epoch_us(p.time) * 1e-6 AS time_s
FROM plots p
JOIN frag_groups g
  ON g.aircraft_id = p.aircraft_id
 AND g.radar_id = p.radar_id
 AND g.win = CAST(floor(epoch_us(p.time) / $fragment_us) AS BIGINT)
WHERE p.associable AND p.time >= $t_from AND p.time < $t_to;
