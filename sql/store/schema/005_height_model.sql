-- Produces: schema version 5.  Table height_model: per run, the measurement
-- model that placed the plots, one row per parameter:
--   run_id, parameter (qnh_hpa: sea-level pressure, hPa; isa_deviation_k:
--   temperature deviation from ISA, K; geoid_offset_m: geoid above the WGS84
--   ellipsoid, m; refractivity_n0: surface refractivity, N-units;
--   refractivity_scale_height_m: its scale height, m), value, sigma (standard
--   error in the parameter's unit; NULL for a value given, not estimated),
--   unit, source ('setting': a known value from the run's settings;
--   'estimated': solved from the fragments).
-- View latest_height_model: those of the latest successful run.
CREATE TABLE IF NOT EXISTS height_model (
    run_id     INTEGER NOT NULL,
    parameter  VARCHAR NOT NULL,
    value      DOUBLE,
    sigma      DOUBLE,
    unit       VARCHAR NOT NULL,
    source     VARCHAR NOT NULL
);
CREATE OR REPLACE VIEW latest_height_model AS
    SELECT h.* FROM height_model h JOIN latest_run USING (run_id);
