-- Produces: (radar_ids_normal, aircraft_ids_normal): whether every distinct
-- radar_id / aircraft_id of src_raw is already as stored (Unicode NFC, no white
-- space at either end, not empty), so that canonical.sql may keep the column as
-- it is.  Keeping it keeps DuckDB's dictionary encoding of a Parquet column, on
-- which the site lookups of checked.sql run once per distinct value: the
-- normalising expression on every row costs ~50 % more time per file.
-- radalign_blank: the white-space characters (ingest_checks.set_rules).
WITH r AS (SELECT DISTINCT CAST(radar_id AS VARCHAR) AS v FROM src_raw WHERE radar_id IS NOT NULL),
     a AS (SELECT DISTINCT CAST(aircraft_id AS VARCHAR) AS v FROM src_raw WHERE aircraft_id IS NOT NULL)
SELECT (SELECT coalesce(bool_and(v IS NOT DISTINCT FROM
                                 nullif(trim(nfc_normalize(v), getvariable('radalign_blank')), '')), true) FROM r),
       (SELECT coalesce(bool_and(v IS NOT DISTINCT FROM
                                 nullif(trim(nfc_normalize(v), getvariable('radalign_blank')), '')), true) FROM a);
