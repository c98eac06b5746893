-- Produces: the view src_checked: src_canon with its radar's site, with
-- `reason` = why the row is refused (NULL for a good row) and `use_polar` =
-- whether the polar form places it.  Duplicates are judged later (dup_keys).
-- The first failing rule names the reason.  A plot that is not associable (no
-- Mode S address) may lack a height: a PSR-only plot is stored, not refused.  (A flat CASE: DuckDB 2.0 mis-evaluated
-- isnan() inside a nested CASE here.)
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
           (c.range_m IS NOT NULL OR c.azimuth_deg IS NOT NULL OR c.range_bad OR c.azimuth_bad) AS use_polar
    FROM src_canon c
)
SELECT *,
    CASE
        WHEN radar_id IS NULL THEN 'radar_id is null'
        WHEN site_height_m IS NULL THEN 'radar_id not in sites'
        WHEN aircraft_id IS NULL AND associable THEN 'aircraft_id is null'
        WHEN time IS NULL THEN 'time is null or not a time'
        WHEN altitude_bad THEN 'altitude_m is not a number'
        WHEN (altitude_m IS NULL OR NOT isfinite(altitude_m)) AND associable THEN 'altitude_m is null or NaN'
        WHEN use_polar AND range_bad THEN 'range_m is not a number'
        WHEN use_polar AND (range_m IS NULL OR NOT isfinite(range_m)) THEN 'range_m is null or NaN'
        WHEN use_polar AND range_m <= 0 THEN 'range_m <= 0'
        WHEN use_polar AND azimuth_bad THEN 'azimuth_deg is not a number'
        WHEN use_polar AND (azimuth_deg IS NULL OR NOT isfinite(azimuth_deg)) THEN 'azimuth_deg is null or NaN'
        WHEN use_polar AND (azimuth_deg < 0 OR azimuth_deg >= 360) THEN 'azimuth_deg outside [0, 360)'
        WHEN use_polar AND abs(altitude_m - site_height_m) > range_m THEN 'range_m shorter than the height difference'
        WHEN NOT use_polar AND lat_bad THEN 'lat_deg is not a number'
        WHEN NOT use_polar AND lon_bad THEN 'lon_deg is not a number'
        WHEN NOT use_polar AND (lat_deg IS NULL OR NOT isfinite(lat_deg)) THEN 'no position: range_m/azimuth_deg and lat_deg are null or NaN'
        WHEN NOT use_polar AND (lon_deg IS NULL OR NOT isfinite(lon_deg)) THEN 'lon_deg is null or NaN'
        WHEN lat_deg IS NOT NULL AND abs(lat_deg) > 90 THEN 'lat_deg outside [-90, 90]'
        WHEN NOT use_polar AND (lon_deg < -180 OR lon_deg > 360) THEN 'lon_deg outside [-180, 360]'
        ELSE NULL
    END AS reason
FROM j;
