-- Produces: (radar_id, n_plots, file_ids) for the first radar of $radars with
-- stored plots whose input form is unknown (stored before schema version 2
-- from a Parquet/CSV file): --update-sites cannot tell which form to recompute.
SELECT radar_id, count(*), string_agg(DISTINCT CAST(file_id AS VARCHAR), ', ' ORDER BY CAST(file_id AS VARCHAR))
FROM plots
WHERE list_contains($radars, radar_id) AND input_form IS NULL
GROUP BY radar_id
ORDER BY radar_id
LIMIT 1;
