-- Produces: schema version 6.  What a run's results are tied to:
--   runs.reference: 'network' (biases tied to the sites, clock offsets up to a
--     common constant) or 'adsb' (--reference adsb: biases also tied to
--     quality-gated ADS-B positions, clock offsets absolute: the radar's time
--     stamp minus GNSS time).  Runs before version 6: 'network'.
--   radar_time_offset.time_reference: what an offset is measured against:
--     'mean-zero' (the estimable radars' offsets average zero), 'radar:ID'
--     (that radar's offset is zero) or 'adsb' (absolute, GNSS time).  Rows
--     before version 6 are labelled from their run's time_reference setting
--     (a reference radar that fell back to the mean-zero gauge is in the
--     run's warnings only).
--   adsb_residual: per run and radar, the plots matched to the same
--     aircraft's ADS-B track (quality-gated, interpolated to the plot time)
--     and their residuals against it before correction (as measured) and after
--     it (the run's biases and clock offset removed): n_plots, n_aircraft,
--     range_rms_*_m (slant range, m), azimuth_rms_*_deg, along_track_rms_*_m
--     (horizontal, along the aircraft's velocity, m).  RMS over the plots
--     within 5 robust standard deviations (outliers are counted in n_outliers).
-- Views latest_radar_time_offset (recreated for the new column) and latest_adsb_residual.
ALTER TABLE runs ADD COLUMN reference VARCHAR DEFAULT 'network';
UPDATE runs SET reference = 'network' WHERE reference IS NULL;
ALTER TABLE radar_time_offset ADD COLUMN time_reference VARCHAR;
UPDATE radar_time_offset SET time_reference = coalesce(
    (SELECT 'radar:' || json_extract_string(r.settings_json, '$.time_reference')
     FROM runs r WHERE r.run_id = radar_time_offset.run_id), 'mean-zero');
CREATE TABLE IF NOT EXISTS adsb_residual (
    run_id                   INTEGER NOT NULL,
    radar_id                 VARCHAR NOT NULL,
    n_plots                  BIGINT NOT NULL,
    n_aircraft               INTEGER NOT NULL,
    n_outliers               BIGINT NOT NULL,
    range_rms_before_m       DOUBLE,
    range_rms_after_m        DOUBLE,
    azimuth_rms_before_deg   DOUBLE,
    azimuth_rms_after_deg    DOUBLE,
    along_track_rms_before_m DOUBLE,
    along_track_rms_after_m  DOUBLE
);
CREATE OR REPLACE VIEW latest_run AS
    SELECT * FROM runs WHERE status = 'success' ORDER BY run_id DESC LIMIT 1;
CREATE OR REPLACE VIEW latest_radar_time_offset AS
    SELECT t.* FROM radar_time_offset t JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW latest_adsb_residual AS
    SELECT a.* FROM adsb_residual a JOIN latest_run USING (run_id);
