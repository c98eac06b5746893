-- Produces: the ADS-B reports in [$t_from, $t_to) that give both a pressure
-- altitude and a geometric height, at NACp >= $min_nacp (NUCp + 2 where only
-- NUCp is given): aircraft_key, time_s (s since 1970, GNSS), lat_deg,
-- lon_deg, pressure_altitude_ft, geometric_altitude_m (WGS84 ellipsoid).
-- Every $stride-th report of an aircraft (reports come once a second and
-- their errors are correlated within the aircraft: more add time, not
-- information).
SELECT aircraft_key, time_s, lat_deg, lon_deg, pressure_altitude_ft, geometric_altitude_m
FROM (
    SELECT aircraft_id AS aircraft_key, epoch_us(time) * 1e-6 AS time_s, lat_deg, lon_deg,
           pressure_altitude_ft, geometric_altitude_m,
           row_number() OVER (PARTITION BY aircraft_id ORDER BY time) AS nth
    FROM adsb_reports
    WHERE pressure_altitude_ft IS NOT NULL AND geometric_altitude_m IS NOT NULL
      AND time >= $t_from AND time < $t_to
      AND coalesce(nacp, CASE WHEN nucp >= 5 THEN least(nucp + 2, 11) END) >= $min_nacp
)
WHERE nth % $stride = 0
ORDER BY aircraft_key, time_s;
