-- Produces: per group of frag_groups (gid order) what the joint solve needs to
-- move pressure-only plots with the height model: gid, radar_id, n_plots,
-- pressure_share (share of the group's plots placed from pressure altitude:
-- altitude_m NULL and pressure_altitude_ft given, 0..1) and, over those
-- plots (NULL when none): pressure_ft (mean pressure altitude, ft),
-- pressure_x_m / pressure_y_m (mean r sin(az), r cos(az) of the measured
-- slant range and azimuth, m: where the height model's gradients are taken,
-- as plot_height_m does) and pressure_time_s (mean time, s since 1970).  The
-- same join as estimate/align/plots.sql, one aggregate pass, made once per run.
SELECT g.gid, any_value(g.radar_id) AS radar_id,
       count(*) AS n_plots,
       avg(CASE WHEN p.altitude_m IS NULL AND p.pressure_altitude_ft IS NOT NULL THEN 1.0 ELSE 0.0 END)
           AS pressure_share,
       avg(CASE WHEN p.altitude_m IS NULL THEN CAST(p.pressure_altitude_ft AS DOUBLE) END) AS pressure_ft,
       avg(CASE WHEN p.altitude_m IS NULL THEN p.range_m * sin(radians(p.azimuth_deg)) END) AS pressure_x_m,
       avg(CASE WHEN p.altitude_m IS NULL THEN p.range_m * cos(radians(p.azimuth_deg)) END) AS pressure_y_m,
       avg(CASE WHEN p.altitude_m IS NULL THEN epoch_us(p.time) * 1e-6 END) AS pressure_time_s
FROM frag_groups g
LEFT JOIN plots p
  ON g.aircraft_id = p.aircraft_id
 AND g.radar_id = p.radar_id
 AND g.win = CAST(floor(epoch_us(p.time) / $fragment_us) AS BIGINT)
 AND p.associable AND p.time >= $t_from AND p.time < $t_to
GROUP BY g.gid
ORDER BY g.gid;
