-- Produces: the whole radalign store, schema version 1.
-- Tables: schema_version, sites, ingested_files, plots, rejected_plots, runs,
-- run_iterations, radar_bias, radar_noise, radar_time_offset, pair_time_offset,
-- fragment, fragment_radar, alignment_pair, alerts; views latest_* and
-- radar_bias_history.  Applied once, on first use of a new database file.

CREATE TABLE IF NOT EXISTS schema_version (
    version     INTEGER NOT NULL,
    applied_at  TIMESTAMP NOT NULL
);

CREATE TABLE IF NOT EXISTS sites (
    radar_id    VARCHAR PRIMARY KEY,
    lat_deg     DOUBLE NOT NULL,
    lon_deg     DOUBLE NOT NULL,
    height_m    DOUBLE NOT NULL,
    name        VARCHAR,
    sac         INTEGER,
    sic         INTEGER,
    loaded_at   TIMESTAMP NOT NULL
);

CREATE SEQUENCE IF NOT EXISTS file_id_seq START 1;
CREATE TABLE IF NOT EXISTS ingested_files (
    file_id        INTEGER PRIMARY KEY,
    path           VARCHAR NOT NULL,
    size_bytes     BIGINT NOT NULL,
    content_sha256 VARCHAR NOT NULL UNIQUE,
    format         VARCHAR NOT NULL,
    rows_read      BIGINT NOT NULL,
    rows_stored    BIGINT NOT NULL,
    rows_rejected  BIGINT NOT NULL,
    ingested_at    TIMESTAMP NOT NULL
);

-- Both position forms are always filled in; time is UTC.
CREATE TABLE IF NOT EXISTS plots (
    radar_id      VARCHAR NOT NULL,
    aircraft_id   VARCHAR,
    time          TIMESTAMP NOT NULL,
    range_m       DOUBLE NOT NULL,
    azimuth_deg   DOUBLE NOT NULL,
    altitude_m    DOUBLE NOT NULL,
    lat_deg       DOUBLE NOT NULL,
    lon_deg       DOUBLE NOT NULL,
    associable    BOOLEAN NOT NULL,   -- false: no cross-radar identity (e.g. no Mode S address)
    mode_3a       VARCHAR,
    track_number  INTEGER,
    report_type   VARCHAR,
    file_id       INTEGER NOT NULL
);

CREATE TABLE IF NOT EXISTS rejected_plots (
    file_id       INTEGER NOT NULL,
    row_number    BIGINT,             -- 1-based row of the source file, when it has rows
    radar_id      VARCHAR,
    aircraft_id   VARCHAR,
    time_text     VARCHAR,
    range_m       DOUBLE,
    azimuth_deg   DOUBLE,
    altitude_m    DOUBLE,
    lat_deg       DOUBLE,
    lon_deg       DOUBLE,
    reason        VARCHAR NOT NULL
);

CREATE SEQUENCE IF NOT EXISTS run_id_seq START 1;
CREATE TABLE IF NOT EXISTS runs (
    run_id         INTEGER PRIMARY KEY,
    started_at     TIMESTAMP NOT NULL,
    finished_at    TIMESTAMP,
    status         VARCHAR NOT NULL,   -- running, success, failed, interrupted, incomplete
    message        VARCHAR,
    time_from      TIMESTAMP,
    time_to        TIMESTAMP,
    n_plots        BIGINT,
    n_fragments    BIGINT,
    n_fragments_used BIGINT,
    n_iterations   INTEGER,
    converged      BOOLEAN,
    workflow       VARCHAR,
    settings_json  VARCHAR NOT NULL,
    input_files_json VARCHAR,
    pid            INTEGER
);

CREATE TABLE IF NOT EXISTS run_iterations (
    run_id                 INTEGER NOT NULL,
    iteration              INTEGER NOT NULL,
    cost                   DOUBLE,
    residual_rms_m         DOUBLE,
    max_azimuth_step_deg   DOUBLE,
    max_range_step_m       DOUBLE,
    fragments_used         BIGINT,
    fragment_radars_used   BIGINT
);

CREATE TABLE IF NOT EXISTS radar_bias (
    run_id                 INTEGER NOT NULL,
    radar_id               VARCHAR NOT NULL,
    azimuth_bias_deg       DOUBLE,
    azimuth_bias_sigma_deg DOUBLE,
    range_bias_m           DOUBLE,
    range_bias_sigma_m     DOUBLE,
    range_gain             DOUBLE,
    range_gain_sigma       DOUBLE,
    n_fragments            BIGINT NOT NULL,
    estimable              BOOLEAN NOT NULL,
    reason                 VARCHAR
);

CREATE TABLE IF NOT EXISTS radar_noise (
    run_id                 INTEGER NOT NULL,
    radar_id               VARCHAR NOT NULL,
    range_noise_m          DOUBLE,
    azimuth_noise_deg      DOUBLE,
    n_groups               BIGINT
);

CREATE TABLE IF NOT EXISTS radar_time_offset (
    run_id               INTEGER NOT NULL,
    radar_id             VARCHAR NOT NULL,
    time_offset_s        DOUBLE,
    time_offset_sigma_s  DOUBLE,
    n_pairs              INTEGER,
    estimable            BOOLEAN NOT NULL,
    reason               VARCHAR
);

CREATE TABLE IF NOT EXISTS pair_time_offset (
    run_id               INTEGER NOT NULL,
    radar_a              VARCHAR NOT NULL,
    radar_b              VARCHAR NOT NULL,
    time_offset_s        DOUBLE NOT NULL,   -- offset of radar_a relative to radar_b
    time_offset_sigma_s  DOUBLE,
    n_plots              BIGINT NOT NULL,
    n_fragments          BIGINT NOT NULL
);

CREATE TABLE IF NOT EXISTS fragment (
    run_id          INTEGER NOT NULL,
    fragment_id     BIGINT NOT NULL,
    aircraft_id     VARCHAR NOT NULL,
    start_time      TIMESTAMP NOT NULL,
    end_time        TIMESTAMP NOT NULL,
    centre_lat_deg  DOUBLE,
    centre_lon_deg  DOUBLE,
    centre_h_m      DOUBLE,
    heading_deg     DOUBLE,            -- clockwise from north, [0, 180): a line, not a direction
    cross_rms_m     DOUBLE,            -- RMS of the radar-centred plots about the mean line
    length_m        DOUBLE,
    n_radars        INTEGER NOT NULL,  -- radars with enough plots
    n_radars_used   INTEGER NOT NULL,  -- of those, passing the straightness gate
    n_plots         BIGINT NOT NULL,
    used            BOOLEAN NOT NULL,
    reason          VARCHAR            -- why not used
);

CREATE TABLE IF NOT EXISTS fragment_radar (
    run_id          INTEGER NOT NULL,
    fragment_id     BIGINT NOT NULL,
    radar_id        VARCHAR NOT NULL,
    n_plots         BIGINT NOT NULL,
    centroid_range_m     DOUBLE,       -- centroid of the corrected plots, in this radar's polar frame
    centroid_azimuth_deg DOUBLE,
    centroid_h_m         DOUBLE,
    cross_m         DOUBLE,            -- centroid's cross-track position along the fragment normal
    cross_sigma_m   DOUBLE,            -- its modelled standard deviation
    own_rms_m       DOUBLE,            -- RMS about this radar's own line
    expected_rms_m  DOUBLE,            -- what this radar's noise model predicts for it
    used            BOOLEAN NOT NULL,
    reason          VARCHAR
);

CREATE TABLE IF NOT EXISTS alignment_pair (
    run_id          INTEGER NOT NULL,
    fragment_id     BIGINT NOT NULL,
    radar_a         VARCHAR NOT NULL,
    radar_b         VARCHAR NOT NULL,
    d_m             DOUBLE NOT NULL,   -- <c_a - c_b, n>, cross-track offset of a from b, uncorrected plots
    d_var_m2        DOUBLE,            -- modelled variance of d_m (and of residual_m)
    n_a             BIGINT NOT NULL,
    n_b             BIGINT NOT NULL,
    normal_north    DOUBLE NOT NULL,   -- n = (sin A, -cos A) in (north, east)
    normal_east     DOUBLE NOT NULL,
    range_a_m       DOUBLE,
    azimuth_a_deg   DOUBLE,
    h_a_m           DOUBLE,
    range_b_m       DOUBLE,
    azimuth_b_deg   DOUBLE,
    h_b_m           DOUBLE,
    residual_m      DOUBLE             -- the same offset after the final correction (the solver's residual)
);

CREATE TABLE IF NOT EXISTS alerts (
    run_id          INTEGER NOT NULL,
    radar_id        VARCHAR NOT NULL,
    kind            VARCHAR NOT NULL,
    previous_value  DOUBLE,
    value           DOUBLE,
    change          DOUBLE,
    threshold       DOUBLE,
    message         VARCHAR NOT NULL,
    raised_at       TIMESTAMP NOT NULL
);

CREATE OR REPLACE VIEW latest_run AS
    SELECT * FROM runs WHERE status = 'success' ORDER BY run_id DESC LIMIT 1;
CREATE OR REPLACE VIEW latest_radar_bias AS
    SELECT b.* FROM radar_bias b JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW latest_radar_time_offset AS
    SELECT t.* FROM radar_time_offset t JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW latest_pair_time_offset AS
    SELECT p.* FROM pair_time_offset p JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW latest_fragment AS
    SELECT f.* FROM fragment f JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW latest_alignment_pair AS
    SELECT a.* FROM alignment_pair a JOIN latest_run USING (run_id);
CREATE OR REPLACE VIEW radar_bias_history AS
    SELECT r.run_id, r.started_at, r.time_from, r.time_to, b.radar_id,
           b.azimuth_bias_deg, b.azimuth_bias_sigma_deg,
           b.range_bias_m, b.range_bias_sigma_m, b.estimable,
           t.time_offset_s, t.time_offset_sigma_s
    FROM runs r
    JOIN radar_bias b USING (run_id)
    LEFT JOIN radar_time_offset t ON t.run_id = b.run_id AND t.radar_id = b.radar_id
    WHERE r.status = 'success';
