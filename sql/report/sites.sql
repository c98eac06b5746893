-- Produces: the stored radar sites in radar_id order (the column order of
-- pipeline.sites.Site: radar_id, lat_deg, lon_deg, height_m, name, sac, sic).
SELECT radar_id, lat_deg, lon_deg, height_m, name, sac, sic
FROM sites
ORDER BY radar_id;
