-- Produces: per radar of run $run_id, the approximate radius of its coverage:
-- the largest ground distance (m) from the antenna of the centroids of its
-- used fragment groups (slant range reduced by the height difference, flat
-- approximation: good enough for a map), and how many used groups it has.
SELECT fr.radar_id,
       max(sqrt(greatest(fr.centroid_range_m * fr.centroid_range_m
                         - (fr.centroid_h_m - s.height_m) * (fr.centroid_h_m - s.height_m), 0))) AS radius_m,
       count(*) AS n_groups
FROM fragment_radar fr
JOIN sites s USING (radar_id)
WHERE fr.run_id = $run_id AND fr.used
GROUP BY fr.radar_id
ORDER BY fr.radar_id;
