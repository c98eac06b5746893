-- Produces: one row: rows read, and the time span of the rows whose time parses
-- (to bound the search for already-stored duplicates in checked.sql).
SELECT count(*) AS rows_read, min({time_expr}) AS tmin, max({time_expr}) AS tmax FROM adsb_raw;
