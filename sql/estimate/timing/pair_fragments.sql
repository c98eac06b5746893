-- Produces: per (fragment, radar pair a < b) the sums of the along-track time
-- differences of method stage 4, and the fragment's ground speed:
-- fid, radar_a, radar_b, sum_ab, n_ab, sum_ba, n_ba, n_a, n_b, speed_mps.
-- Method: for every plot of a, find where b's track passes the plot's
-- along-track position and the time b saw the aircraft there, dt = t_a -
-- that; the same for b's plots against a.  The fragment is straight and
-- unaccelerated (gated), so b's track is taken straightened by its
-- least-squares line s = c + v t: interpolating between b's consecutive
-- (straightened) plots is then exactly evaluating that line,
-- t_b(s) = (s - c) / v, which carries none of b's along-track noise and no
-- noise-sized denominator.  A plot of a is matched only where b's track
-- covers its position (s within b's first and last plot), as segment
-- interpolation would.  The pair's offset (a relative to b) in the fragment
-- is (sum_ab - sum_ba) / (n_ab + n_ba).
-- Reads the registered table track_points (fid, radar, time_s from the
-- fragment start, along_m) of straight, corrected fragments.
WITH fit AS (
    SELECT fid, radar,
           regr_slope(along_m, time_s)     AS v,
           regr_intercept(along_m, time_s) AS c,
           count(*)                        AS n,
           min(time_s)                     AS t_first,
           max(time_s)                     AS t_last
    FROM track_points
    GROUP BY ALL
    HAVING count(*) >= 3 AND abs(regr_slope(along_m, time_s)) > 1.0
),
span AS (
    SELECT *, least(c + v * t_first, c + v * t_last)    AS s_min,
              greatest(c + v * t_first, c + v * t_last) AS s_max
    FROM fit
),
matched AS (
    SELECT p.fid, p.radar AS radar_p, q.radar AS radar_q,
           p.time_s - (p.along_m - q.c) / q.v AS dt
    FROM track_points p
    JOIN span q ON q.fid = p.fid AND q.radar <> p.radar
    WHERE p.along_m BETWEEN q.s_min AND q.s_max
),
sums AS (
    SELECT fid,
           least(radar_p, radar_q)    AS radar_a,
           greatest(radar_p, radar_q) AS radar_b,
           sum(dt)   FILTER (WHERE radar_p < radar_q) AS sum_ab,
           count(dt) FILTER (WHERE radar_p < radar_q) AS n_ab,
           sum(dt)   FILTER (WHERE radar_p > radar_q) AS sum_ba,
           count(dt) FILTER (WHERE radar_p > radar_q) AS n_ba
    FROM matched
    GROUP BY ALL
)
SELECT s.*, fa.n AS n_a, fb.n AS n_b, 0.5 * (abs(fa.v) + abs(fb.v)) AS speed_mps
FROM sums s
JOIN fit fa ON fa.fid = s.fid AND fa.radar = s.radar_a
JOIN fit fb ON fb.fid = s.fid AND fb.radar = s.radar_b
WHERE s.n_ab > 0 AND s.n_ba > 0;
