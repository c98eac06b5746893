-- Produces: the plots of the groups in frag_groups, streamed to the Python
-- alignment stage: gid, range_m, azimuth_deg (as stored, uncorrected),
-- height_m (the height that places the plot: plot_height_m, the one place
-- that decides it, sql/store/schema/002_measured_height.sql; where the radar
-- saw it, for the height model's gradients and rates: hs, the radar's row of
-- height_model_sites_of(), empty on a store alone) and time_s
-- (seconds since 1970, the radar's own clock; used by the clock-offset stage).  The join keeps only plots of kept
-- (fragment, radar) groups.
SELECT g.gid, p.range_m, p.azimuth_deg,
       -- The guard is plot_height_m's own coalesce, repeated: DuckDB hoists the
       -- macro's pressure branch (pow, exp, trigonometry) into projections it
       -- computes for every row; guarded, only pressure-only plots pay for it
       -- (a third of this query's CPU on an archive of geometric heights).
       CASE WHEN p.altitude_m IS NOT NULL THEN p.altitude_m
            ELSE plot_height_m(p.altitude_m, p.pressure_altitude_ft, hs, p.range_m, p.azimuth_deg,
                               epoch_us(p.time) * 1e-6) END AS height_m,
       epoch_us(p.time) * 1e-6 AS time_s
FROM plots p
JOIN frag_groups g
  ON g.aircraft_id = p.aircraft_id
 AND g.radar_id = p.radar_id
 AND g.win = CAST(floor(epoch_us(p.time) / $fragment_us) AS BIGINT)
LEFT JOIN height_model_sites_of() hs ON hs.radar_id = p.radar_id
WHERE p.associable AND p.time >= $t_from AND p.time < $t_to;
