-- Produces: the measurement model of run $run_id (table height_model), one row
-- per parameter: parameter, value, sigma (NULL: a known value), unit, source
-- ('setting', 'estimated' or 'prior'), ordered by the report (pipeline/report/height_model.py).
SELECT parameter, value, sigma, unit, source
FROM height_model
WHERE run_id = $run_id
ORDER BY list_position(['refractivity_n0', 'refractivity_scale_height_m', 'qnh_hpa', 'isa_deviation_k',
                        'geoid_offset_m'], parameter) NULLS LAST, parameter;
