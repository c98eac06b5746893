-- Produces: how run $run_id's fragments and fragment-radar groups were used:
-- one row per (level, used, reason) with its count; level is 'fragment'
-- (table fragment) or 'fragment-radar' (table fragment_radar).
SELECT 'fragment' AS level, used, coalesce(reason, '') AS reason, count(*) AS n
FROM fragment WHERE run_id = $run_id
GROUP BY ALL
UNION ALL
SELECT 'fragment-radar' AS level, used, coalesce(reason, '') AS reason, count(*) AS n
FROM fragment_radar WHERE run_id = $run_id
GROUP BY ALL
ORDER BY level, used DESC, n DESC;
