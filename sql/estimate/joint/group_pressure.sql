-- Produces: per group of frag_groups (gid order) what the joint solve needs to
-- move pressure-only plots with the height model: gid, radar_id, n_plots,
-- pressure_share, pressure_ft, pressure_x_m, pressure_y_m, pressure_time_s
-- (meanings, units and the plots they describe: estimate/align/groups.sql,
-- whose one aggregate pass over the plots made them).  No plot is read here.
SELECT gid, radar_id, n_plots, pressure_share, pressure_ft, pressure_x_m, pressure_y_m, pressure_time_s
FROM frag_groups
ORDER BY gid;
