-- Produces: rows in plots for the good rows of the file ($file_id) that carry
-- both position forms already (no geometry to compute; the polar form is the
-- input form), in file order.  {order_by} is "ORDER BY row_number" when
-- src_final joins (final.sql), and empty when it keeps the file's order by
-- itself (final_clean.sql).
INSERT INTO plots (radar_id, aircraft_id, time, range_m, azimuth_deg, altitude_m, lat_deg, lon_deg,
                   associable, mode_3a, track_number, report_type, file_id,
                   pressure_altitude_ft, height_source, input_form)
SELECT radar_id, aircraft_id, time, range_m, azimuth_deg, alt_m, lat_deg, lon_deg,
       associable, mode_3a, track_number, report_type, $file_id,
       pressure_ft, CASE WHEN alt_m IS NOT NULL THEN 'geometric' WHEN pressure_ft IS NOT NULL THEN 'pressure (ISA)' END,
       'polar'
FROM src_final
WHERE final_reason IS NULL
{order_by};
