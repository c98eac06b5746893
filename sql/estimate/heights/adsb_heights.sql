-- Produces: the temp table adsb_plot_heights, one row per (aircraft_key, time)
-- of a pressure-only plot (altitude_m NULL, pressure_altitude_ft given) in
-- [$t_from, $t_to) of the store's table ({store_plots}: its full name, quoted,
-- since the run's temp view plots hides it) whose aircraft has ADS-B geometric heights on both sides of
-- the plot's time no more than $max_gap_us apart: aircraft_key (the plot's
-- aircraft_id trimmed and upper-cased, as adsb_reports.aircraft_id is stored:
-- a Mode S plot's id is the ICAO address, in whatever case the input gave it),
-- time (the plot's time stamp), height_m (WGS84 ellipsoidal, linear between
-- the bracketing reports; a report at the plot's very time is taken as it is)
-- and gap_s (the bracket's length, s); pressure_altitude_ft, lat_deg, lon_deg:
-- the plot's (the first radar's, where several saw the aircraft then; the
-- pairs that calibrate the height model, adsb_height_pairs.sql).  The plot's time is the radar's clock,
-- the reports' GNSS time: the difference (<= 1.5 s) moves a climbing aircraft
-- by its vertical rate times it (README, "Heights from ADS-B").
CREATE OR REPLACE TEMP TABLE adsb_plot_heights AS
WITH pts AS (
    SELECT upper(trim(aircraft_id)) AS aircraft_key, time,
           min(pressure_altitude_ft) AS pressure_altitude_ft, min(lat_deg) AS lat_deg, min(lon_deg) AS lon_deg
    FROM {store_plots}
    WHERE altitude_m IS NULL AND pressure_altitude_ft IS NOT NULL
      AND time >= $t_from AND time < $t_to
      AND regexp_full_match(upper(trim(aircraft_id)), '[0-9A-F]{6}')
    GROUP BY ALL
), a AS (
    SELECT aircraft_id AS aircraft_key, time, geometric_altitude_m AS h_m
    FROM adsb_reports
    WHERE geometric_altitude_m IS NOT NULL
      AND time >= $t_from - to_microseconds($max_gap_us) AND time < $t_to + to_microseconds($max_gap_us)
), prev AS (
    SELECT p.*, a.time AS t0, a.h_m AS h0
    FROM pts p ASOF JOIN a ON p.aircraft_key = a.aircraft_key AND p.time >= a.time
), nxt AS (
    SELECT p.aircraft_key, p.time, a.time AS t1, a.h_m AS h1
    FROM pts p ASOF JOIN a ON p.aircraft_key = a.aircraft_key AND p.time <= a.time
)
SELECT prev.aircraft_key, prev.time, prev.pressure_altitude_ft, prev.lat_deg, prev.lon_deg,
       CASE WHEN t1 = t0 THEN h0
            ELSE h0 + (h1 - h0) * (epoch_us(prev.time) - epoch_us(t0)) / (epoch_us(t1) - epoch_us(t0)) END
           AS height_m,
       (epoch_us(t1) - epoch_us(t0)) * 1e-6 AS gap_s
FROM prev JOIN nxt USING (aircraft_key, time)
WHERE epoch_us(t1) - epoch_us(t0) <= $max_gap_us;
