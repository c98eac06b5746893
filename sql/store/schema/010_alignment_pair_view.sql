-- Produces: schema version 10.  alignment_pair is a view of the same name and
-- columns as before, whose per-radar columns are read from fragment_radar (the
-- same run, fragment and radar) instead of being stored twice:
--   n_a, n_b = fragment_radar.n_plots; range_a_m, azimuth_a_deg, h_a_m (and _b)
--   = its centroid_range_m, centroid_azimuth_deg, centroid_h_m; d_var_m2 =
--   cross_sigma_m_a^2 + cross_sigma_m_b^2; residual_m = cross_m_a - cross_m_b
--   (the values a run computed for those columns, to the last bit).
-- Stored per pair (table alignment_pair_data): run_id, fragment_id, radar_a,
-- radar_b, d_m (on the uncorrected plots: not in fragment_radar), normal_north,
-- normal_east.  A run writes 6 MB (of 17) fewer on a 6 h archive.  Rows of
-- runs before version 10 stay as they were written (table alignment_pair_v9,
-- read through the view).  The view's rows come ordered by run_id,
-- fragment_id, radar_a, radar_b.  LEFT joins (every pair has both radars'
-- rows): they keep DuckDB from joining fragment_radar with itself first,
-- which doubles a query's time.  latest_alignment_pair is recreated over it.
DROP VIEW IF EXISTS latest_alignment_pair;
ALTER TABLE alignment_pair RENAME TO alignment_pair_v9;
CREATE TABLE IF NOT EXISTS alignment_pair_data (
    run_id          INTEGER NOT NULL,
    fragment_id     BIGINT NOT NULL,
    radar_a         VARCHAR NOT NULL,
    radar_b         VARCHAR NOT NULL,
    d_m             DOUBLE NOT NULL,   -- <c_a - c_b, n>, cross-track offset of a from b, uncorrected plots
    normal_north    DOUBLE NOT NULL,   -- n = (sin A, -cos A) in (north, east)
    normal_east     DOUBLE NOT NULL
);
CREATE OR REPLACE VIEW alignment_pair AS
    SELECT * FROM (
        SELECT p.run_id, p.fragment_id, p.radar_a, p.radar_b, p.d_m,
               a.cross_sigma_m * a.cross_sigma_m + b.cross_sigma_m * b.cross_sigma_m AS d_var_m2,
               a.n_plots AS n_a, b.n_plots AS n_b, p.normal_north, p.normal_east,
               a.centroid_range_m AS range_a_m, a.centroid_azimuth_deg AS azimuth_a_deg, a.centroid_h_m AS h_a_m,
               b.centroid_range_m AS range_b_m, b.centroid_azimuth_deg AS azimuth_b_deg, b.centroid_h_m AS h_b_m,
               a.cross_m - b.cross_m AS residual_m
        FROM alignment_pair_data p
        LEFT JOIN fragment_radar a ON a.run_id = p.run_id AND a.fragment_id = p.fragment_id AND a.radar_id = p.radar_a
        LEFT JOIN fragment_radar b ON b.run_id = p.run_id AND b.fragment_id = p.fragment_id AND b.radar_id = p.radar_b
        UNION ALL
        SELECT run_id, fragment_id, radar_a, radar_b, d_m, d_var_m2, n_a, n_b, normal_north, normal_east,
               range_a_m, azimuth_a_deg, h_a_m, range_b_m, azimuth_b_deg, h_b_m, residual_m
        FROM alignment_pair_v9
    )
    ORDER BY run_id, fragment_id, radar_a, radar_b;
CREATE OR REPLACE VIEW latest_alignment_pair AS
    SELECT a.* FROM alignment_pair a JOIN latest_run USING (run_id);
