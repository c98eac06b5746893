-- Produces: rows in plots for the good rows of the file ($file_id) that lack
-- one position form, in file order; radalign_fill_position (a vectorised
-- Python function, pipeline/ingest.py) computes it on WGS84 from the radar's
-- site; a plot without a height (PSR-only, not associable) is placed at the
-- antenna's height.  {order_by}: see insert_complete.sql.
INSERT INTO plots
SELECT radar_id, aircraft_id, time, g.range_m, g.azimuth_deg, altitude_m, g.lat_deg, g.lon_deg,
       associable, mode_3a, track_number, report_type, $file_id
FROM (
    SELECT *, radalign_fill_position(use_polar, site_lat_deg, site_lon_deg, site_height_m,
                                     range_m, azimuth_deg, coalesce(altitude_m, site_height_m),
                                     lat_deg, lon_deg) AS g
    FROM src_final
    WHERE final_reason IS NULL
)
{order_by};
