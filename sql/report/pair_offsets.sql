-- Produces: for radars $radar_a and $radar_b in run $run_id, one row per used
-- fragment they share: the fragment centre, the normal n (north, east), the
-- final cross-track offset d_m = residual_m (after correction) and its
-- variance, and both radars' corrected centroids in their own polar frames.
SELECT a.fragment_id, f.centre_lat_deg, f.centre_lon_deg, f.centre_h_m,
       a.normal_north, a.normal_east, a.d_m, a.d_var_m2, a.residual_m,
       a.range_a_m, a.azimuth_a_deg, a.h_a_m, a.range_b_m, a.azimuth_b_deg, a.h_b_m
FROM alignment_pair a
JOIN fragment f ON f.run_id = a.run_id AND f.fragment_id = a.fragment_id
WHERE a.run_id = $run_id AND a.radar_a = $radar_a AND a.radar_b = $radar_b
ORDER BY a.fragment_id;
