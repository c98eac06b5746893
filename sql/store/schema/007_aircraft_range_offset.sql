-- Produces: schema version 7.  Table aircraft_range_offset: per run, the range
-- offset the joint solve estimated for each aircraft of its last solve (the
-- SSR transponder's reply delay beyond the nominal 3 us: the same slant-range
-- offset for every radar interrogating the aircraft; a zero-mean nuisance with
-- prior sigma transponder_sigma_m):
--   run_id, aircraft_id, range_offset_m (m, added to every radar's measured
--   range of that aircraft), range_offset_sigma_m (its standard error, m, given
--   the other parameters), n_fragments (used fragments of the aircraft).
-- No rows when the offsets are not modelled (transponder_sigma_m = 0, or the
-- "paper" estimator).  View latest_aircraft_range_offset: those of the latest
-- successful run.
CREATE TABLE IF NOT EXISTS aircraft_range_offset (
    run_id               INTEGER NOT NULL,
    aircraft_id          VARCHAR NOT NULL,
    range_offset_m       DOUBLE NOT NULL,
    range_offset_sigma_m DOUBLE,
    n_fragments          BIGINT NOT NULL
);
CREATE OR REPLACE VIEW latest_aircraft_range_offset AS
    SELECT a.* FROM aircraft_range_offset a JOIN latest_run USING (run_id);
