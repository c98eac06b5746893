-- Produces: one row per radar of run $run_id with plots matched to ADS-B
-- (table adsb_residual, written by --reference adsb runs): plots, aircraft,
-- outliers left out of the RMS, and the RMS residuals against ADS-B before
-- and after correction (range m, azimuth deg, along-track m), with the
-- radar's clock offset and what it is measured against (time_reference).
SELECT a.radar_id, a.n_plots, a.n_aircraft, a.n_outliers,
       a.range_rms_before_m, a.range_rms_after_m, a.azimuth_rms_before_deg, a.azimuth_rms_after_deg,
       a.along_track_rms_before_m, a.along_track_rms_after_m,
       t.time_offset_s, t.time_offset_sigma_s, t.time_reference
FROM adsb_residual a
LEFT JOIN radar_time_offset t ON t.run_id = a.run_id AND t.radar_id = a.radar_id
WHERE a.run_id = $run_id
ORDER BY a.radar_id;
