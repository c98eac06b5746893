-- Produces: schema version 2.  Plots keep what the sensor measured and how each
-- was given:
--   plots.altitude_m           geometric height above the WGS84 ellipsoid, m;
--                              NULL when the input gave none (now nullable)
--   plots.pressure_altitude_ft Mode C/S pressure altitude, ft (NULL when not given)
--   plots.height_source        height that placed the stored geometry:
--                              'geometric' (altitude_m) or 'pressure (ISA)'
--                              (pressure_altitude_ft x 0.3048 m, provisional)
--   plots.input_form           'polar' (range/azimuth given; lat/lon derived or
--                              kept) or 'geographic' (lat/lon given; range/azimuth
--                              derived from the site): what --update-sites
--                              recomputes from
--   rejected_plots.pressure_altitude_ft
-- and the macro plot_height_m(altitude_m, pressure_altitude_ft): the one place
-- that says which height places a plot (ingest and the run both call it).
-- Plots stored before version 2 were all given a height in altitude_m
-- ('geometric'); their input form is known only for ASTERIX files (polar).

ALTER TABLE plots ALTER COLUMN altitude_m DROP NOT NULL;
ALTER TABLE plots ADD COLUMN pressure_altitude_ft DOUBLE;
ALTER TABLE plots ADD COLUMN height_source VARCHAR DEFAULT 'geometric';
ALTER TABLE plots ALTER COLUMN height_source DROP DEFAULT;
ALTER TABLE plots ADD COLUMN input_form VARCHAR;
UPDATE plots SET input_form = 'polar'
WHERE file_id IN (SELECT file_id FROM ingested_files WHERE format = 'asterix');
ALTER TABLE rejected_plots ADD COLUMN pressure_altitude_ft DOUBLE;

-- Provisional: a pressure altitude taken as the height of the ISA atmosphere
-- (1 ft = 0.3048 m).  The height model of the run replaces this expression.
CREATE OR REPLACE MACRO plot_height_m(altitude_m, pressure_altitude_ft) AS
    coalesce(altitude_m, CAST(pressure_altitude_ft AS DOUBLE) * 0.3048);
