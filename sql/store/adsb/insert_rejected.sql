-- Produces: the refused rows of adsb_checked appended to rejected_adsb_reports
-- under $file_id, with their reason.
INSERT INTO rejected_adsb_reports
SELECT $file_id, row_number, aircraft_id, time_text, lat_deg, lon_deg, geometric_altitude_m,
       pressure_altitude_ft, reason
FROM adsb_checked WHERE reason IS NOT NULL ORDER BY row_number;
