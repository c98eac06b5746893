-- Produces: rows added to dup_keys (see dup_keys.sql) for the plot keys that
-- occur more than once among the good rows of this file (keep_row = the first
-- row, which is stored) and are not already stored (those stay keep_row = -1:
-- one row per key).
INSERT INTO dup_keys
SELECT g.radar_id, g.aircraft_id, g.time, g.keep_row
FROM (
    SELECT radar_id, aircraft_id, time, min(row_number) AS keep_row
    FROM src_checked
    WHERE reason IS NULL AND associable
    GROUP BY radar_id, aircraft_id, time
    HAVING count(*) > 1
) g
ANTI JOIN dup_keys d
  ON d.radar_id = g.radar_id AND d.aircraft_id = g.aircraft_id AND d.time = g.time;
