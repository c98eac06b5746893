-- Produces: one row per fragment of frag_groups in fid order: fid,
-- aircraft_id, and the first and last plot time over its radars.
SELECT fid, min(aircraft_id) AS aircraft_id, min(t_min) AS t_min, max(t_max) AS t_max
FROM frag_groups
GROUP BY fid
ORDER BY fid;
