-- Produces: rows in plots for the good rows of the file ($file_id) that lack
-- one position form, in file order; radalign_fill_position (a vectorised
-- Python function, pipeline/store/ingest_geometry.py) computes it on WGS84
-- from the radar's site at height_m (see checked.sql: a pressure-only plot is
-- placed at its ISA height, and height_source says so; a plot without a height,
-- PSR-only and not associable, is placed at the antenna's height, its
-- altitude_m and height_source NULL).  {order_by}: see insert_complete.sql.
INSERT INTO plots (radar_id, aircraft_id, time, range_m, azimuth_deg, altitude_m, lat_deg, lon_deg,
                   associable, mode_3a, track_number, report_type, file_id,
                   pressure_altitude_ft, height_source, input_form)
SELECT radar_id, aircraft_id, time, g.range_m, g.azimuth_deg, alt_m, g.lat_deg, g.lon_deg,
       associable, mode_3a, track_number, report_type, $file_id,
       pressure_ft, CASE WHEN alt_m IS NOT NULL THEN 'geometric' WHEN pressure_ft IS NOT NULL THEN 'pressure (ISA)' END,
       CASE WHEN use_polar THEN 'polar' ELSE 'geographic' END
FROM (
    SELECT *, radalign_fill_position(use_polar, site_lat_deg, site_lon_deg, site_height_m,
                                     range_m, azimuth_deg, coalesce(height_m, site_height_m),
                                     lat_deg, lon_deg) AS g
    FROM src_final
    WHERE final_reason IS NULL
)
{order_by};
