-- Produces: the alerts raised by run $run_id (radar, kind, values, message).
SELECT radar_id, kind, previous_value, value, change, threshold, message
FROM alerts
WHERE run_id = $run_id
ORDER BY radar_id, kind;
