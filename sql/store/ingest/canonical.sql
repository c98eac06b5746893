-- Produces: the view src_canon, one row per source row in the store's types:
-- row_number, radar_id, aircraft_id (Unicode NFC, trimmed of white space, NULL
-- when empty), time (UTC TIMESTAMP, NULL when unparseable), time_text,
-- numeric columns as DOUBLE (NULL when not a number, *_bad flags say so),
-- associable and the ASTERIX extras.  Reads the view src_raw, which the
-- ingest code makes from the file with every contract column present (absent
-- ones as typed NULLs).  {time_expr} is one of the fixed expressions in
-- pipeline/store/ingest_checks.py (TIME_EXPRESSIONS), chosen by the source
-- column's type; {radar_id_expr} and {aircraft_id_expr} are fixed ones too
-- (ingest_checks.id_expressions): the plain text, or its normalised form when
-- any value of the file needs it (ids_normal.sql).
CREATE OR REPLACE TEMP VIEW src_canon AS
SELECT
    row_number,
    {radar_id_expr}                                    AS radar_id,
    {aircraft_id_expr}                                 AS aircraft_id,
    {time_expr}                                        AS time,
    CAST(time AS VARCHAR)                              AS time_text,
    TRY_CAST(range_m AS DOUBLE)                        AS range_m,
    TRY_CAST(azimuth_deg AS DOUBLE)                    AS azimuth_deg,
    TRY_CAST(altitude_m AS DOUBLE)                     AS altitude_m,
    TRY_CAST(pressure_altitude_ft AS DOUBLE)           AS pressure_altitude_ft,
    TRY_CAST(lat_deg AS DOUBLE)                        AS lat_deg,
    TRY_CAST(lon_deg AS DOUBLE)                        AS lon_deg,
    (range_m IS NOT NULL AND TRY_CAST(range_m AS DOUBLE) IS NULL)         AS range_bad,
    (azimuth_deg IS NOT NULL AND TRY_CAST(azimuth_deg AS DOUBLE) IS NULL) AS azimuth_bad,
    (altitude_m IS NOT NULL AND TRY_CAST(altitude_m AS DOUBLE) IS NULL)   AS altitude_bad,
    (pressure_altitude_ft IS NOT NULL AND TRY_CAST(pressure_altitude_ft AS DOUBLE) IS NULL) AS pressure_bad,
    (lat_deg IS NOT NULL AND TRY_CAST(lat_deg AS DOUBLE) IS NULL)         AS lat_bad,
    (lon_deg IS NOT NULL AND TRY_CAST(lon_deg AS DOUBLE) IS NULL)         AS lon_bad,
    (associable IS NOT NULL AND TRY_CAST(associable AS BOOLEAN) IS NULL)  AS associable_bad,
    coalesce(TRY_CAST(associable AS BOOLEAN), true)    AS associable,
    CAST(mode_3a AS VARCHAR)                           AS mode_3a,
    TRY_CAST(track_number AS INTEGER)                  AS track_number,
    CAST(report_type AS VARCHAR)                       AS report_type
FROM src_raw;
