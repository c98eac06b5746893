-- Produces: the temp table frag_groups, one row per (fragment, radar) group
-- that the alignment uses: gid (0..G-1, dense), fid (0..F-1, dense fragment
-- number), aircraft_id, win (fragment window number: floor(time / fragment
-- length) on a fixed UTC grid, so any time slice cuts the same fragments),
-- radar_id, n_plots, t_min/t_max, and what the joint solve needs to move
-- pressure-only plots with the height model: pressure_share (share of the
-- group's plots placed from pressure altitude: altitude_m NULL and
-- pressure_altitude_ft given, 0..1) and, over the plots with altitude_m NULL
-- (NULL when none): pressure_ft (mean pressure altitude, ft), pressure_x_m /
-- pressure_y_m (mean r sin(az), r cos(az) of the measured slant range and
-- azimuth, m: where the height model's gradients are taken, as plot_height_m
-- does) and pressure_time_s (mean time, s since 1970).
-- Plots described: every associable plot of the slice with the group's
-- (aircraft_id, win, radar_id), which is exactly what estimate/align/plots.sql
-- joins to the group and the alignment uses (n_plots, t_min, t_max and the
-- pressure figures all describe those plots).
-- Kept: radars with >= $min_plots plots in the fragment that are not special
-- targets (below), fragments with >= $min_radars such radars.
-- $pressure, $special: whether the slice has plots with altitude_m NULL, and
-- special targets (estimate/align/slice_kinds.sql).  When it has neither (most
-- archives) the second branch of g makes the groups with only their counts and
-- times (the pressure figures NULL, the share 0): the per-plot work of the first
-- branch, carried through the hash table of a pass over every plot, costs
-- about a tenth of the statement's CPU.  The branch not taken is folded away
-- unread.  Numbered in the order (win, aircraft_id, radar_id): one window over
-- the fragments (f, a quarter as many rows) gives each its fid and first gid
-- (the groups of the fragments before it), and a window partitioned by
-- fragment the radar's place in its own, ordered by radar_id.  A window over
-- every group ordered by (fid, radar_id) numbered them the same way at about a
-- tenth more of the statement's CPU on two DuckDB threads (one sort of all the
-- groups' wide rows; the partitions are small sorts, run in parallel); on one
-- thread it is the cheaper of the two.
CREATE OR REPLACE TEMP TABLE frag_groups AS
WITH g AS (
    SELECT aircraft_id,
           CAST(floor(epoch_us(time) / $fragment_us) AS BIGINT) AS win,
           radar_id,
           count(*)         AS n_plots,
           min(time)        AS t_min,
           max(time)        AS t_max,
           count(*) FILTER (WHERE $pressure AND altitude_m IS NULL AND pressure_altitude_ft IS NOT NULL)
                            AS n_pressure,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN CAST(pressure_altitude_ft AS DOUBLE) END)
                            AS pressure_ft,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN range_m * sin(radians(azimuth_deg)) END)
                            AS pressure_x_m,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN range_m * cos(radians(azimuth_deg)) END)
                            AS pressure_y_m,
           avg(CASE WHEN $pressure AND altitude_m IS NULL THEN epoch_us(time) * 1e-6 END)
                            AS pressure_time_s
    FROM plots
    WHERE ($pressure OR $special) AND associable AND time >= $t_from AND time < $t_to
    GROUP BY aircraft_id, win, radar_id
    -- CAT048 I048/020 test, simulated and field-monitor (RAB) targets are
    -- stored but not aircraft (labels: pipeline/asterix/columns.py): they do
    -- not make a group (they carry their own addresses, so in practice no
    -- group holds any).
    HAVING count(*) - count(*) FILTER (WHERE $special AND report_type IS NOT NULL
               AND (contains(report_type, '[test]') OR contains(report_type, '[simulated]')
                    OR contains(report_type, '[field monitor]')))
           >= $min_plots
    UNION ALL
    SELECT aircraft_id,
           CAST(floor(epoch_us(time) / $fragment_us) AS BIGINT) AS win,
           radar_id,
           count(*), min(time), max(time),
           0, CAST(NULL AS DOUBLE), CAST(NULL AS DOUBLE), CAST(NULL AS DOUBLE), CAST(NULL AS DOUBLE)
    FROM plots
    WHERE NOT ($pressure OR $special) AND associable AND time >= $t_from AND time < $t_to
    GROUP BY aircraft_id, win, radar_id
    HAVING count(*) >= $min_plots
),
f AS (
    -- Numbered window-major: plots stream in time order, so a batch of them
    -- touches a narrow range of gids (the Python sums stay local in memory).
    SELECT aircraft_id, win,
           CAST(row_number() OVER w - 1 AS INTEGER)          AS fid,
           CAST(sum(count(*)) OVER w - count(*) AS INTEGER)  AS first_gid
    FROM g
    GROUP BY aircraft_id, win
    HAVING count(*) >= $min_radars
    WINDOW w AS (ORDER BY win, aircraft_id ROWS BETWEEN UNBOUNDED PRECEDING AND CURRENT ROW)
)
SELECT f.first_gid + CAST(row_number() OVER (PARTITION BY f.fid ORDER BY g.radar_id) - 1 AS INTEGER) AS gid,
       f.fid,
       g.aircraft_id, g.win, g.radar_id, g.n_plots, g.t_min, g.t_max,
       g.n_pressure / g.n_plots AS pressure_share,
       g.pressure_ft, g.pressure_x_m, g.pressure_y_m, g.pressure_time_s
FROM g JOIN f ON f.aircraft_id = g.aircraft_id AND f.win = g.win;
