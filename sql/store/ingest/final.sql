-- Produces: the view src_final: src_checked with duplicates judged, i.e.
-- final_reason = the row's reason, or why it duplicates another plot.  Used
-- when dup_keys has rows; otherwise final_clean.sql gives the same view
-- without the join.
CREATE OR REPLACE TEMP VIEW src_final AS
SELECT c.*,
       coalesce(c.reason, CASE
           WHEN d.keep_row = -1 THEN 'duplicate of a stored plot (radar, aircraft, time)'
           WHEN d.keep_row IS NOT NULL AND c.row_number <> d.keep_row
               THEN 'duplicate plot in file (radar, aircraft, time)'
       END) AS final_reason
FROM src_checked c
LEFT JOIN dup_keys d
  ON d.radar_id = c.radar_id AND d.aircraft_id = c.aircraft_id AND d.time = c.time;
