-- Produces: the temp table dup_keys(radar_id, aircraft_id, time, keep_row):
-- plot keys (same radar, aircraft and time) that occur more than once among
-- the good rows of this file (keep_row = the first row, which is stored), or
-- that are already stored (keep_row = -1: every row of the file is refused).
-- $tmin/$tmax bound the stored plots looked at, so the check scans only the
-- file's time span.
CREATE OR REPLACE TEMP TABLE dup_keys AS
SELECT radar_id, aircraft_id, time, min(row_number) AS keep_row
FROM src_checked
WHERE reason IS NULL AND associable
GROUP BY radar_id, aircraft_id, time
HAVING count(*) > 1;

INSERT INTO dup_keys
SELECT DISTINCT c.radar_id, c.aircraft_id, c.time, -1
FROM src_checked c
SEMI JOIN (
    SELECT radar_id, aircraft_id, time FROM plots
    WHERE time BETWEEN $tmin AND $tmax
) p ON p.radar_id = c.radar_id AND p.aircraft_id = c.aircraft_id AND p.time = c.time
WHERE c.reason IS NULL AND c.associable;
