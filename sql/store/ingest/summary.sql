-- Produces: (rows_read, rows_good, time_min, time_max, has_both_forms) of the
-- file being ingested; has_both_forms is true when every good row already
-- carries the polar and the geographic form.
SELECT count(*),
       count(*) FILTER (WHERE reason IS NULL),
       min(time) FILTER (WHERE reason IS NULL),
       max(time) FILTER (WHERE reason IS NULL),
       coalesce(bool_and(use_polar AND lat_deg IS NOT NULL AND lon_deg IS NOT NULL
                         AND NOT isnan(lat_deg) AND NOT isnan(lon_deg))
                FILTER (WHERE reason IS NULL), true)
FROM src_checked;
