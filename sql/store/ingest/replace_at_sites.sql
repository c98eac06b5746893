-- Produces: the stored plots of the radars $radars placed again from their
-- (just replaced) sites row: plots given in polar form keep range/azimuth and
-- get lat/lon computed anew; plots given in geographic form keep lat/lon and
-- get range/azimuth computed anew (radalign_fill_position, at the placement
-- height plot_height_m; a PSR-only plot without a height at the antenna's
-- height, as at ingest).  Returns the number of plots updated.
UPDATE plots
SET range_m = n.g.range_m, azimuth_deg = n.g.azimuth_deg, lat_deg = n.g.lat_deg, lon_deg = n.g.lon_deg
FROM (
    SELECT p.rowid AS rid,
           radalign_fill_position(
               p.input_form = 'polar', s.lat_deg, s.lon_deg, s.height_m,
               CASE WHEN p.input_form = 'polar' THEN p.range_m END,
               CASE WHEN p.input_form = 'polar' THEN p.azimuth_deg END,
               coalesce(plot_height_m(p.altitude_m, p.pressure_altitude_ft), s.height_m),
               CASE WHEN p.input_form = 'geographic' THEN p.lat_deg END,
               CASE WHEN p.input_form = 'geographic' THEN p.lon_deg END) AS g
    FROM plots p
    JOIN sites s ON s.radar_id = p.radar_id
    WHERE list_contains($radars, p.radar_id)
) n
WHERE plots.rowid = n.rid;
