-- Produces: the good rows of adsb_checked appended to adsb_reports under $file_id,
-- in the source's row order.
INSERT INTO adsb_reports
SELECT aircraft_id, time, lat_deg, lon_deg, geometric_altitude_m, pressure_altitude_ft,
       nacp, nic, nucp, sac, sic, time_source, $file_id
FROM adsb_checked WHERE reason IS NULL ORDER BY row_number;
