-- Produces: one row per estimable radar of run $run_id, in radar_id order, with
-- what a CAT063 sensor status report carries: the radar's SAC/SIC (NULL when
-- the site has none), its azimuth and range biases, range gain (NULL when not
-- estimated) and clock offset (NULL when the radar's offset is not estimable).
SELECT b.radar_id,
       s.sac,
       s.sic,
       b.azimuth_bias_deg,
       b.range_bias_m,
       b.range_gain,
       CASE WHEN t.estimable THEN t.time_offset_s END AS time_offset_s
FROM radar_bias b
LEFT JOIN sites s ON s.radar_id = b.radar_id
LEFT JOIN radar_time_offset t ON t.run_id = b.run_id AND t.radar_id = b.radar_id
WHERE b.run_id = $run_id AND b.estimable
ORDER BY b.radar_id;
