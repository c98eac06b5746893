-- Produces: the final cross-track residual of every radar pair in every used
-- fragment of run $run_id: residual_m (m) and its modelled variance d_var_m2.
SELECT radar_a, radar_b, residual_m, d_var_m2
FROM alignment_pair
WHERE run_id = $run_id AND residual_m IS NOT NULL;
