-- Produces: the (pressure altitude, geometric height) pairs that calibrate the
-- height model: the pressure-only plots placed by ADS-B (the temp table
-- adsb_plot_heights, estimate/heights/adsb_heights): aircraft_key, time_s (s
-- since 1970), lat_deg, lon_deg (the plot's stored position), the plot's
-- pressure_altitude_ft and geometric_altitude_m (the interpolated ADS-B
-- height, WGS84 ellipsoid).  Every $stride-th pair of an aircraft: plots come
-- every few seconds and their errors are correlated within the aircraft, so
-- more add time, not information.
SELECT aircraft_key, time_s, lat_deg, lon_deg, pressure_altitude_ft, geometric_altitude_m
FROM (
    SELECT aircraft_key, epoch_us(time) * 1e-6 AS time_s, lat_deg, lon_deg, pressure_altitude_ft,
           height_m AS geometric_altitude_m,
           row_number() OVER (PARTITION BY aircraft_key ORDER BY time) AS nth
    FROM adsb_plot_heights
)
WHERE nth % $stride = 0
ORDER BY aircraft_key, time_s;
