-- Produces: the raw stored plots (uncorrected range, azimuth, altitude) of the
-- fragments $fragment_ids of run $run_id, for each fragment's used radars
-- (restricted to the radars $radars unless that is NULL), with the fragment's
-- centre: fragment_id, radar_id, time_s (s since 1970), range_m, azimuth_deg,
-- height_m (plot_height_m: the height the run places it at), centre_lat_deg, centre_lon_deg, centre_h_m.  A fragment's plots
-- are its aircraft's plots of those radars in [start_time, end_time].
SELECT f.fragment_id, fr.radar_id,
       epoch_us(p.time) * 1e-6 AS time_s,
       p.range_m, p.azimuth_deg, plot_height_m(p.altitude_m, p.pressure_altitude_ft) AS height_m,
       f.centre_lat_deg, f.centre_lon_deg, f.centre_h_m
FROM fragment f
JOIN fragment_radar fr
  ON fr.run_id = f.run_id AND fr.fragment_id = f.fragment_id AND fr.used
JOIN plots p
  ON p.aircraft_id = f.aircraft_id AND p.radar_id = fr.radar_id
 AND p.time >= f.start_time AND p.time <= f.end_time
WHERE f.run_id = $run_id
  AND list_contains($fragment_ids, f.fragment_id)
  AND ($radars IS NULL OR list_contains($radars, fr.radar_id))
  AND p.associable
ORDER BY f.fragment_id, fr.radar_id, p.time;
