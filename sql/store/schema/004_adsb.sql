-- Produces: the ADS-B tables.  adsb_reports holds one row per ADS-B report
-- (from `radalign ingest --adsb` Parquet/CSV files, or CAT021 records of any
-- recording): aircraft_id is the ICAO 24-bit address as six upper-case hex
-- digits (as plots.aircraft_id from I048/220, so the two join); time is the
-- UTC time of applicability (see time_source); geometric_altitude_m is above
-- the WGS84 ellipsoid.  rejected_adsb_reports holds what validation refused.
CREATE TABLE IF NOT EXISTS adsb_reports (
    aircraft_id           VARCHAR NOT NULL,
    time                  TIMESTAMP NOT NULL,
    lat_deg               DOUBLE NOT NULL,
    lon_deg               DOUBLE NOT NULL,    -- [-180, 180)
    geometric_altitude_m  DOUBLE,             -- NULL: not reported (then pressure_altitude_ft is there)
    pressure_altitude_ft  DOUBLE,             -- barometric (standard atmosphere), FL x 100 ft
    nacp                  TINYINT,            -- navigation accuracy category for position, 0..11
    nic                   TINYINT,            -- navigation integrity category, 0..11 (DO-260A/B)
    nucp                  TINYINT,            -- navigation uncertainty category, 0..9 (DO-260)
    sac                   SMALLINT,           -- CAT021 I021/010 ground station, NULL from files
    sic                   SMALLINT,
    time_source           VARCHAR,            -- CAT021: '071' applicability, '073' reception, '077' transmission; NULL from files
    file_id               INTEGER NOT NULL
);

CREATE TABLE IF NOT EXISTS rejected_adsb_reports (
    file_id               INTEGER NOT NULL,
    row_number            BIGINT,             -- 1-based row of the source file (or record of a recording)
    aircraft_id           VARCHAR,
    time_text             VARCHAR,
    lat_deg               DOUBLE,
    lon_deg               DOUBLE,
    geometric_altitude_m  DOUBLE,
    pressure_altitude_ft  DOUBLE,
    reason                VARCHAR NOT NULL
);

-- A plot without a height (a PSR-only CAT048 plot: no Mode S address, no
-- flight level) is stored, with associable = false, and placed at its
-- antenna's height; its altitude_m stays NULL.
ALTER TABLE plots ALTER COLUMN altitude_m DROP NOT NULL;
