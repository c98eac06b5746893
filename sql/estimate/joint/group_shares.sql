-- Produces: per group of frag_groups (gid order) the figures the joint solve
-- reads of every group: n_plots, pressure_share (0..1) and pressure_ft (mean
-- pressure altitude of its pressure-only plots, ft; 0 where it has none:
-- such a group moves with no height model term).  Numbers only, no radar ids
-- and no NULLs, so fetched as plain arrays: the place and time of the
-- pressure-only plots (estimate/joint/group_pressure.sql) are read only when
-- enough plots are pressure-only for the height model to be solved.
SELECT n_plots, pressure_share, coalesce(pressure_ft, 0.0) AS pressure_ft
FROM frag_groups
ORDER BY gid;
