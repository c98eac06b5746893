-- Produces: the temp table frag_groups, one row per (fragment, radar) group
-- that the alignment uses: gid (0..G-1, dense), fid (0..F-1, dense fragment
-- number), aircraft_id, win (fragment window number: floor(time / fragment
-- length) on a fixed UTC grid, so any time slice cuts the same fragments),
-- radar_id, n_plots, t_min/t_max.
-- Plots used: associable ones that are not special targets (below).
-- Kept: radars with >= $min_plots plots in the fragment, fragments with >=
-- $min_radars such radars.  One aggregate pass over the plots of the slice.
CREATE OR REPLACE TEMP TABLE frag_groups AS
WITH g AS (
    SELECT aircraft_id,
           CAST(floor(epoch_us(time) / $fragment_us) AS BIGINT) AS win,
           radar_id,
           count(*)         AS n_plots,
           min(time)        AS t_min,
           max(time)        AS t_max
    FROM plots
    WHERE associable AND time >= $t_from AND time < $t_to
      -- CAT048 I048/020 test, simulated and field-monitor (RAB) targets are
      -- stored but not aircraft (labels: pipeline/asterix/columns.py)
      AND NOT (report_type IS NOT NULL AND (contains(report_type, '[test]')
               OR contains(report_type, '[simulated]') OR contains(report_type, '[field monitor]')))
    GROUP BY ALL
    HAVING count(*) >= $min_plots
),
f AS (
    SELECT aircraft_id, win
    FROM g
    GROUP BY ALL
    HAVING count(*) >= $min_radars
)
-- Numbered window-major: plots stream in time order, so a batch of them
-- touches a narrow range of gids (the Python sums stay local in memory).
SELECT CAST(row_number() OVER (ORDER BY g.win, g.aircraft_id, g.radar_id) - 1 AS INTEGER) AS gid,
       CAST(dense_rank() OVER (ORDER BY g.win, g.aircraft_id) - 1 AS INTEGER)             AS fid,
       g.*
FROM g SEMI JOIN f ON f.aircraft_id = g.aircraft_id AND f.win = g.win;
