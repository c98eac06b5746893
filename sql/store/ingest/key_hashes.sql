-- Produces: one column h = hash(radar_id, aircraft_id, time) per row of the
-- file that has a cross-radar identity.  The ingest code sorts these to see
-- cheaply whether any plot key can occur twice in the file: only then is the
-- exact (and much slower) search of dup_keys_in_file.sql run.  Equal keys
-- always have equal hashes, so no duplicate is missed; the refused rows are
-- hashed too (they can only add false alarms), which spares evaluating the
-- rules here.
SELECT hash(radar_id, aircraft_id, time) AS h
FROM src_canon
WHERE associable;
