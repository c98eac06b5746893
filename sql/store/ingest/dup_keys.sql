-- Produces: the temp table dup_keys(radar_id, aircraft_id, time, keep_row) with
-- the plot keys (same radar, aircraft and time) of the file's good rows that
-- are already stored (keep_row = -1: every row of the file with it is refused).
-- dup_keys_in_file.sql may add the keys that occur twice within the file.
-- $tmin/$tmax bound the stored plots looked at, so the check scans only the
-- file's time span.
CREATE OR REPLACE TEMP TABLE dup_keys AS
SELECT DISTINCT c.radar_id, c.aircraft_id, c.time, CAST(-1 AS BIGINT) AS keep_row
FROM src_checked c
SEMI JOIN (
    SELECT radar_id, aircraft_id, time FROM plots
    WHERE time BETWEEN $tmin AND $tmax
) p ON p.radar_id = c.radar_id AND p.aircraft_id = c.aircraft_id AND p.time = c.time
WHERE c.reason IS NULL AND c.associable;
