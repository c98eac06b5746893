-- Produces: the radar pair (radar_a < radar_b) of run $run_id that shares the
-- most used fragments, with that count (ties: first pair in radar order).
SELECT radar_a, radar_b, count(*) AS n_fragments
FROM alignment_pair
WHERE run_id = $run_id
GROUP BY ALL
ORDER BY n_fragments DESC, radar_a, radar_b
LIMIT 1;
