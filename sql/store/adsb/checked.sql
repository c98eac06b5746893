-- Produces: the temp table adsb_checked, one row per source row of the view
-- adsb_raw (which the ingest code makes from the file or the decoded CAT021
-- records, with every column present), in the store's types: aircraft_id
-- normalised (trimmed, upper case), time as a UTC TIMESTAMP, longitude in
-- [-180, 180), and `reason` = why the row is refused (NULL for a good row;
-- the first failing rule names it).  Duplicates (same aircraft_id and time,
-- in the file or already stored) are refused after the first.
-- {time_expr} is one of the fixed expressions of pipeline/store/ingest.py
-- (_TIME_EXPRESSIONS), chosen by the source column's type.
CREATE OR REPLACE TEMP TABLE adsb_checked AS
WITH c AS (
    SELECT
        row_number,
        upper(trim(CAST(aircraft_id AS VARCHAR)))                          AS aircraft_id,
        {time_expr}                                                        AS time,
        CAST(time AS VARCHAR)                                              AS time_text,
        TRY_CAST(lat_deg AS DOUBLE)                                        AS lat_deg,
        TRY_CAST(lon_deg AS DOUBLE)                                        AS lon_deg,
        TRY_CAST(geometric_altitude_m AS DOUBLE)                           AS geometric_altitude_m,
        TRY_CAST(pressure_altitude_ft AS DOUBLE)                           AS pressure_altitude_ft,
        TRY_CAST(nacp AS DOUBLE)                                           AS nacp,
        TRY_CAST(nic AS DOUBLE)                                            AS nic,
        TRY_CAST(nucp AS DOUBLE)                                           AS nucp,
        TRY_CAST(sac AS SMALLINT)                                          AS sac,
        TRY_CAST(sic AS SMALLINT)                                          AS sic,
        CAST(time_source AS VARCHAR)                                       AS time_source,
        (lat_deg IS NOT NULL AND TRY_CAST(lat_deg AS DOUBLE) IS NULL)      AS lat_bad,
        (lon_deg IS NOT NULL AND TRY_CAST(lon_deg AS DOUBLE) IS NULL)      AS lon_bad,
        (geometric_altitude_m IS NOT NULL AND TRY_CAST(geometric_altitude_m AS DOUBLE) IS NULL) AS h_bad,
        (pressure_altitude_ft IS NOT NULL AND TRY_CAST(pressure_altitude_ft AS DOUBLE) IS NULL) AS p_bad,
        (nacp IS NOT NULL AND (TRY_CAST(nacp AS DOUBLE) IS NULL
            OR TRY_CAST(nacp AS DOUBLE) NOT IN (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11)))        AS nacp_bad,
        (nic IS NOT NULL AND (TRY_CAST(nic AS DOUBLE) IS NULL
            OR TRY_CAST(nic AS DOUBLE) NOT IN (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11)))         AS nic_bad,
        (nucp IS NOT NULL AND (TRY_CAST(nucp AS DOUBLE) IS NULL
            OR TRY_CAST(nucp AS DOUBLE) NOT IN (0, 1, 2, 3, 4, 5, 6, 7, 8, 9)))                AS nucp_bad
    FROM adsb_raw
), r AS (
    SELECT *,
        CASE
            WHEN aircraft_id IS NULL THEN 'aircraft_id is null'
            WHEN NOT regexp_full_match(aircraft_id, '[0-9A-F]{6}') THEN 'aircraft_id is not an ICAO address (6 hex digits)'
            WHEN time IS NULL THEN 'time is null or not a time'
            WHEN lat_bad THEN 'lat_deg is not a number'
            WHEN lat_deg IS NULL OR NOT isfinite(lat_deg) THEN 'lat_deg is null or NaN'
            WHEN abs(lat_deg) > 90 THEN 'lat_deg outside [-90, 90]'
            WHEN lon_bad THEN 'lon_deg is not a number'
            WHEN lon_deg IS NULL OR NOT isfinite(lon_deg) THEN 'lon_deg is null or NaN'
            WHEN lon_deg < -180 OR lon_deg > 360 THEN 'lon_deg outside [-180, 360]'
            WHEN h_bad THEN 'geometric_altitude_m is not a number'
            WHEN p_bad THEN 'pressure_altitude_ft is not a number'
            WHEN (geometric_altitude_m IS NULL OR NOT isfinite(geometric_altitude_m))
             AND (pressure_altitude_ft IS NULL OR NOT isfinite(pressure_altitude_ft))
                THEN 'no height: geometric_altitude_m and pressure_altitude_ft are null or NaN'
            WHEN nacp_bad THEN 'nacp is not an integer in 0..11'
            WHEN nic_bad THEN 'nic is not an integer in 0..11'
            WHEN nucp_bad THEN 'nucp is not an integer in 0..9'
            ELSE NULL
        END AS reason
    FROM c
), ranked AS (
    SELECT *,
        CASE WHEN reason IS NULL THEN
            row_number() OVER (PARTITION BY reason IS NULL, aircraft_id, time ORDER BY row_number)
        END AS nth
    FROM r
)
SELECT row_number, aircraft_id, time, time_text, lat_deg,
       CASE WHEN lon_deg >= 180 THEN lon_deg - 360 ELSE lon_deg END AS lon_deg,
       CASE WHEN isfinite(geometric_altitude_m) THEN geometric_altitude_m END AS geometric_altitude_m,
       CASE WHEN isfinite(pressure_altitude_ft) THEN pressure_altitude_ft END AS pressure_altitude_ft,
       CAST(nacp AS TINYINT) AS nacp, CAST(nic AS TINYINT) AS nic, CAST(nucp AS TINYINT) AS nucp,
       sac, sic, time_source,
       CASE
           WHEN reason IS NOT NULL THEN reason
           WHEN nth > 1 THEN 'duplicate report (same aircraft_id and time in the file)'
           WHEN EXISTS (SELECT 1 FROM adsb_reports s
                        WHERE s.aircraft_id = ranked.aircraft_id AND s.time = ranked.time
                          AND s.time BETWEEN $tmin AND $tmax)
               THEN 'duplicate report (same aircraft_id and time already stored)'
       END AS reason
FROM ranked;
