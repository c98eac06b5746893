-- Produces: rows in rejected_plots for every refused row of the file being
-- ingested ($file_id), with its reason and whatever values it had.
INSERT INTO rejected_plots (file_id, row_number, radar_id, aircraft_id, time_text, range_m, azimuth_deg,
                            altitude_m, lat_deg, lon_deg, reason, pressure_altitude_ft)
SELECT $file_id, row_number, radar_id, aircraft_id, time_text, range_m, azimuth_deg,
       altitude_m, lat_deg, lon_deg, final_reason, pressure_altitude_ft
FROM src_final
WHERE final_reason IS NOT NULL;
