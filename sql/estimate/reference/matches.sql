-- Produces: the ADS-B matches of the run: one row per plot in [$t_from,
-- $t_to) of the radars $radars (associable, not a test/simulated/field-monitor
-- target) whose aircraft (aircraft_id trimmed and upper-cased = the ICAO
-- address of adsb_reports) has quality-gated reports (NACp >= $min_nacp, or
-- NUCp + 2 where only NUCp is given; a geometric height) on both sides of the
-- plot's time no more than $max_gap_us apart: radar_id, aircraft_key,
-- time_s (the plot's time stamp, s since 1970, radar clock), range_m,
-- azimuth_deg (as stored, uncorrected), and the bracketing reports t0_s,
-- lat0_deg, lon0_deg, h0_m (at or before the plot's time) and t1_s, lat1_deg,
-- lon1_deg, h1_m (strictly after it): GNSS times, WGS84, ellipsoidal heights;
-- and the reports at or before time - $rate_us (te_s, late_deg, lone_deg,
-- he_m) and at or after time + $rate_us (tl_s, latl_deg, lonl_deg, hl_m),
-- within $max_gap_us of those times: the velocity over that longer baseline
-- (a difference over one second would carry the reports' noise, 50 m/s at
-- NACp 8, into the clock's lever).
WITH a AS (
    SELECT aircraft_id AS aircraft_key, time, lat_deg, lon_deg, geometric_altitude_m AS h_m
    FROM adsb_reports
    WHERE geometric_altitude_m IS NOT NULL
      AND coalesce(nacp, CASE WHEN nucp >= 5 THEN least(nucp + 2, 11) END) >= $min_nacp
      AND time >= $t_from - to_microseconds($max_gap_us) AND time < $t_to + to_microseconds($max_gap_us)
), p AS (
    SELECT radar_id, upper(trim(aircraft_id)) AS aircraft_key, time, range_m, azimuth_deg
    FROM plots
    WHERE associable AND time >= $t_from AND time < $t_to
      AND list_contains($radars, radar_id)
      AND NOT (report_type IS NOT NULL AND (contains(report_type, '[test]')
               OR contains(report_type, '[simulated]') OR contains(report_type, '[field monitor]')))
      AND upper(trim(aircraft_id)) IN (SELECT DISTINCT aircraft_key FROM a)
), prev AS (
    SELECT p.*, a.time AS t0, a.lat_deg AS lat0_deg, a.lon_deg AS lon0_deg, a.h_m AS h0_m
    FROM p ASOF JOIN a ON p.aircraft_key = a.aircraft_key AND p.time >= a.time
), both_sides AS (
    SELECT prev.*, a.time AS t1, a.lat_deg AS lat1_deg, a.lon_deg AS lon1_deg, a.h_m AS h1_m
    FROM prev ASOF JOIN a ON prev.aircraft_key = a.aircraft_key AND prev.time < a.time
    WHERE epoch_us(a.time) - epoch_us(prev.t0) <= $max_gap_us
), early AS (
    SELECT b.*, a.time AS te, a.lat_deg AS late_deg, a.lon_deg AS lone_deg, a.h_m AS he_m
    FROM both_sides b ASOF JOIN a
      ON b.aircraft_key = a.aircraft_key AND b.time - to_microseconds($rate_us) >= a.time
), late AS (
    SELECT e.*, a.time AS tl, a.lat_deg AS latl_deg, a.lon_deg AS lonl_deg, a.h_m AS hl_m
    FROM early e ASOF JOIN a
      ON e.aircraft_key = a.aircraft_key AND e.time + to_microseconds($rate_us) <= a.time
)
SELECT radar_id, aircraft_key, epoch_us(time) * 1e-6 AS time_s, range_m, azimuth_deg,
       epoch_us(t0) * 1e-6 AS t0_s, lat0_deg, lon0_deg, h0_m,
       epoch_us(t1) * 1e-6 AS t1_s, lat1_deg, lon1_deg, h1_m,
       epoch_us(te) * 1e-6 AS te_s, late_deg, lone_deg, he_m,
       epoch_us(tl) * 1e-6 AS tl_s, latl_deg, lonl_deg, hl_m
FROM late
WHERE epoch_us(time) - epoch_us(te) <= $rate_us + $max_gap_us
  AND epoch_us(tl) - epoch_us(time) <= $rate_us + $max_gap_us
ORDER BY radar_id, aircraft_key, time;
