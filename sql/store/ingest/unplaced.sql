-- Produces: (radar_id, n_plots) for the first radar of $radars with stored
-- plots that replace_at_sites.sql could not place (NaN geometry).
SELECT radar_id, count(*)
FROM plots
WHERE list_contains($radars, radar_id)
  AND (isnan(range_m) OR isnan(azimuth_deg) OR isnan(lat_deg) OR isnan(lon_deg))
GROUP BY radar_id
ORDER BY radar_id
LIMIT 1;
