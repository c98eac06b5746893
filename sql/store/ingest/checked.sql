-- Produces: the view src_checked: src_canon with its radar's site, with
-- `reason` = why the row is refused (NULL for a good row), `use_polar` =
-- whether the polar form places it, alt_m / pressure_ft (the heights given,
-- NaN as NULL) and height_m (the height that places it: plot_height_m, see
-- sql/store/schema/002_measured_height.sql).  Duplicates are judged later
-- (dup_keys).  The first failing rule names the reason.  A plot that is not
-- associable (no Mode S address) may lack a height: a PSR-only plot is stored,
-- not refused (height_m NULL; insert_geometry.sql places it at the antenna's
-- height).  (A flat CASE: DuckDB 2.0 mis-evaluated isnan() inside a nested
-- CASE here.)
-- The bounds of values a sensor can produce, and the reason texts naming them,
-- are session variables set from IngestBounds (pipeline/store/ingest_checks.py).
-- The site is looked up in maps held in session variables (radar_id -> site
-- latitude, longitude, height), not joined: a query without a join keeps the
-- file's row order, so the plots can be inserted in file order without a sort.
-- (Maps of plain doubles: DuckDB looks a dictionary-encoded radar_id up once per
-- distinct value; a map of structs would cost a lookup per row.)
SET VARIABLE radalign_site_lat = (SELECT map(list(radar_id), list(lat_deg)) FROM sites);
SET VARIABLE radalign_site_lon = (SELECT map(list(radar_id), list(lon_deg)) FROM sites);
SET VARIABLE radalign_site_height = (SELECT map(list(radar_id), list(height_m)) FROM sites);

CREATE OR REPLACE TEMP VIEW src_checked AS
WITH j AS (
    SELECT c.*,
           getvariable('radalign_site_lat')[c.radar_id]    AS site_lat_deg,
           getvariable('radalign_site_lon')[c.radar_id]    AS site_lon_deg,
           getvariable('radalign_site_height')[c.radar_id] AS site_height_m,
           (c.range_m IS NOT NULL OR c.azimuth_deg IS NOT NULL OR c.range_bad OR c.azimuth_bad) AS use_polar,
           -- NaN means "not given" for a height (the other column may give one);
           -- an infinity is kept, and refused by the bounds below.
           CASE WHEN isnan(c.altitude_m) THEN NULL ELSE c.altitude_m END AS alt_m,
           CASE WHEN isnan(c.pressure_altitude_ft) THEN NULL ELSE c.pressure_altitude_ft END AS pressure_ft
    FROM src_canon c
), h AS (
    SELECT *, plot_height_m(alt_m, pressure_ft) AS height_m FROM j
)
SELECT *,
    CASE
        WHEN associable_bad THEN 'associable is not a boolean'
        WHEN radar_id IS NULL THEN 'radar_id is null or empty'
        WHEN site_height_m IS NULL THEN 'radar_id not in sites'
        WHEN aircraft_id IS NULL AND associable THEN 'aircraft_id is null or empty'
        WHEN time IS NULL THEN 'time is null or not a time'
        WHEN time < getvariable('radalign_min_time') THEN getvariable('radalign_reason_time_early')
        WHEN time > getvariable('radalign_max_time') THEN getvariable('radalign_reason_time_late')
        WHEN altitude_bad THEN 'altitude_m is not a number'
        WHEN pressure_bad THEN 'pressure_altitude_ft is not a number'
        WHEN height_m IS NULL AND associable THEN 'no height: altitude_m and pressure_altitude_ft are null or NaN'
        WHEN alt_m < getvariable('radalign_min_altitude_m') OR alt_m > getvariable('radalign_max_altitude_m')
            THEN getvariable('radalign_reason_altitude')
        WHEN pressure_ft < getvariable('radalign_min_pressure_ft') OR pressure_ft > getvariable('radalign_max_pressure_ft')
            THEN getvariable('radalign_reason_pressure')
        WHEN use_polar AND range_bad THEN 'range_m is not a number'
        WHEN use_polar AND (range_m IS NULL OR NOT isfinite(range_m)) THEN 'range_m is null or NaN'
        WHEN use_polar AND range_m <= 0 THEN 'range_m <= 0'
        WHEN use_polar AND range_m > getvariable('radalign_max_range_m') THEN getvariable('radalign_reason_range')
        WHEN use_polar AND azimuth_bad THEN 'azimuth_deg is not a number'
        WHEN use_polar AND (azimuth_deg IS NULL OR NOT isfinite(azimuth_deg)) THEN 'azimuth_deg is null or NaN'
        WHEN use_polar AND (azimuth_deg < 0 OR azimuth_deg >= 360) THEN 'azimuth_deg outside [0, 360)'
        WHEN use_polar AND abs(height_m - site_height_m) > range_m THEN 'range_m shorter than the height difference'
        WHEN NOT use_polar AND lat_bad THEN 'lat_deg is not a number'
        WHEN NOT use_polar AND lon_bad THEN 'lon_deg is not a number'
        WHEN NOT use_polar AND (lat_deg IS NULL OR NOT isfinite(lat_deg)) THEN 'no position: range_m/azimuth_deg and lat_deg are null or NaN'
        WHEN NOT use_polar AND (lon_deg IS NULL OR NOT isfinite(lon_deg)) THEN 'lon_deg is null or NaN'
        WHEN lat_deg IS NOT NULL AND abs(lat_deg) > 90 THEN 'lat_deg outside [-90, 90]'
        WHEN NOT use_polar AND (lon_deg < -180 OR lon_deg > 360) THEN 'lon_deg outside [-180, 360]'
        -- Great-circle distance on a sphere of the mean Earth radius: a bound, not a placement.
        WHEN NOT use_polar AND 2 * 6371008.8 * asin(least(1, sqrt(
                 pow(sin(radians(lat_deg - site_lat_deg) / 2), 2)
                 + cos(radians(lat_deg)) * cos(radians(site_lat_deg))
                   * pow(sin(radians(lon_deg - site_lon_deg) / 2), 2))))
             > getvariable('radalign_max_range_m') THEN getvariable('radalign_reason_far')
        ELSE NULL
    END AS reason
FROM h;
