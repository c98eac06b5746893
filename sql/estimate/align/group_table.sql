-- Produces: the numeric columns of frag_groups in gid order, for the Python
-- stage: gid, fid, radar_idx (0-based position of radar_id in $radars, the
-- run's radar order) and n_plots.
SELECT gid, fid,
       CAST(list_position($radars, radar_id) - 1 AS INTEGER) AS radar_idx,
       n_plots
FROM frag_groups
ORDER BY gid;
