-- Produces: one row of two booleans about the associable plots of the slice
-- [$t_from, $t_to): pressure (some plot has altitude_m NULL: placed from
-- pressure altitude, or not at all) and special (some plot is a CAT048 test,
-- simulated or field-monitor target, by report_type), i.e. whether
-- estimate/align/groups.sql has per-plot work to do for them ($pressure,
-- $special).  Each stops at the first such plot; the store's column
-- statistics answer most archives without reading a plot.
SELECT EXISTS (SELECT 1 FROM plots
               WHERE associable AND altitude_m IS NULL AND time >= $t_from AND time < $t_to) AS pressure,
       EXISTS (SELECT 1 FROM plots
               WHERE associable AND time >= $t_from AND time < $t_to
                 AND report_type IS NOT NULL AND (contains(report_type, '[test]')
                     OR contains(report_type, '[simulated]') OR contains(report_type, '[field monitor]')))
           AS special;
