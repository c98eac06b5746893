-- Produces: per radar, the biases and clock offset (with standard errors and
-- estimability) of run $run_id beside those of run $previous_run_id, for the
-- alert checks.  A radar missing from one run has NULLs on that side.
WITH res AS (
    SELECT b.run_id, b.radar_id, b.estimable, b.reason,
           b.azimuth_bias_deg, b.azimuth_bias_sigma_deg,
           b.range_bias_m, b.range_bias_sigma_m,
           b.range_gain, b.range_gain_sigma,
           t.time_offset_s, t.time_offset_sigma_s,
           t.estimable AS time_estimable, t.reason AS time_reason
    FROM radar_bias b
    LEFT JOIN radar_time_offset t USING (run_id, radar_id)
    WHERE b.run_id IN ($run_id, $previous_run_id)
),
cur AS (SELECT * FROM res WHERE run_id = $run_id),
prev AS (SELECT * FROM res WHERE run_id = $previous_run_id)
SELECT coalesce(c.radar_id, p.radar_id) AS radar_id,
       p.estimable              AS prev_estimable,
       c.estimable              AS cur_estimable,
       c.reason                 AS cur_reason,
       p.azimuth_bias_deg       AS prev_azimuth_bias_deg,
       c.azimuth_bias_deg       AS cur_azimuth_bias_deg,
       p.azimuth_bias_sigma_deg AS prev_azimuth_bias_sigma_deg,
       c.azimuth_bias_sigma_deg AS cur_azimuth_bias_sigma_deg,
       p.range_bias_m           AS prev_range_bias_m,
       c.range_bias_m           AS cur_range_bias_m,
       p.range_bias_sigma_m     AS prev_range_bias_sigma_m,
       c.range_bias_sigma_m     AS cur_range_bias_sigma_m,
       p.range_gain             AS prev_range_gain,
       c.range_gain             AS cur_range_gain,
       p.range_gain_sigma       AS prev_range_gain_sigma,
       c.range_gain_sigma       AS cur_range_gain_sigma,
       p.time_estimable         AS prev_time_estimable,
       c.time_estimable         AS cur_time_estimable,
       c.time_reason            AS cur_time_reason,
       p.time_offset_s          AS prev_time_offset_s,
       c.time_offset_s          AS cur_time_offset_s,
       p.time_offset_sigma_s    AS prev_time_offset_sigma_s,
       c.time_offset_sigma_s    AS cur_time_offset_sigma_s
FROM cur c
FULL OUTER JOIN prev p ON p.radar_id = c.radar_id
ORDER BY radar_id;
