-- Produces: one row per radar of run $run_id: its site, biases and standard
-- errors (radar_bias), clock offset (radar_time_offset), estimated noise
-- (radar_noise), fragments used and the reasons for anything not estimable.
SELECT b.radar_id, s.name, s.lat_deg, s.lon_deg, s.height_m,
       b.estimable, b.reason, b.n_fragments,
       b.azimuth_bias_deg, b.azimuth_bias_sigma_deg,
       b.range_bias_m, b.range_bias_sigma_m,
       b.range_gain, b.range_gain_sigma,
       t.time_offset_s, t.time_offset_sigma_s, t.n_pairs,
       t.estimable AS time_estimable, t.reason AS time_reason,
       n.range_noise_m, n.azimuth_noise_deg, n.n_groups
FROM radar_bias b
LEFT JOIN sites s USING (radar_id)
LEFT JOIN radar_time_offset t ON t.run_id = b.run_id AND t.radar_id = b.radar_id
LEFT JOIN radar_noise n ON n.run_id = b.run_id AND n.radar_id = b.radar_id
WHERE b.run_id = $run_id
ORDER BY b.radar_id;
