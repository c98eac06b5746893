-- Produces: per group of frag_groups (gid order) what the joint solve needs to
-- move pressure-only plots with the height model: gid, n_plots,
-- pressure_share (share of the group's plots placed from pressure altitude:
-- altitude_m NULL and pressure_altitude_ft given, 0..1) and pressure_ft (the
-- mean pressure altitude of those plots, ft; NULL when none).  The same join
-- as estimate/align/plots.sql, one aggregate pass, made once per run.
SELECT g.gid,
       count(*) AS n_plots,
       avg(CASE WHEN p.altitude_m IS NULL AND p.pressure_altitude_ft IS NOT NULL THEN 1.0 ELSE 0.0 END)
           AS pressure_share,
       avg(CASE WHEN p.altitude_m IS NULL THEN CAST(p.pressure_altitude_ft AS DOUBLE) END) AS pressure_ft
FROM frag_groups g
LEFT JOIN plots p
  ON g.aircraft_id = p.aircraft_id
 AND g.radar_id = p.radar_id
 AND g.win = CAST(floor(epoch_us(p.time) / $fragment_us) AS BIGINT)
 AND p.associable AND p.time >= $t_from AND p.time < $t_to
GROUP BY g.gid
ORDER BY g.gid;
