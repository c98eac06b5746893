-- Produces: per (fragment, radar pair a < b) the sums of the along-track time
-- differences of method stage 4, and the fragment's ground speed:
-- fid, radar_a, radar_b, sum_ab, n_ab, sum_ba, n_ba, n_a, n_b, speed_mps.
-- For every plot of a: find the segment k..k+1 of b's track that the plot
-- falls on (ASOF join on the along-track position), interpolate the time at
-- which b saw the aircraft there, dt = t_a - that; the same for b's plots
-- against a.  The fragment is straight and unaccelerated (gated), so b's
-- track is taken straightened by its least-squares line s = c + v t: the
-- interpolation then carries none of b's along-track noise, and its
-- denominator (s1 - s0) is never a noise-sized number.  The pair's offset (a
-- relative to b) in the fragment is (sum_ab - sum_ba) / (n_ab + n_ba).
-- Reads the registered table track_points (fid, radar, time_s from the
-- fragment start, along_m) of straight, corrected fragments.
WITH fit AS (
    SELECT fid, radar,
           regr_slope(along_m, time_s)     AS v,
           regr_intercept(along_m, time_s) AS c,
           count(*)                        AS n
    FROM track_points
    GROUP BY ALL
    HAVING count(*) >= 3 AND abs(regr_slope(along_m, time_s)) > 1.0
),
straight AS (
    SELECT p.fid, p.radar, p.time_s, f.c + f.v * p.time_s AS s_fit
    FROM track_points p JOIN fit f USING (fid, radar)
),
seg AS (
    SELECT fid, radar,
           s_fit AS s0, time_s AS t0,
           lead(s_fit)  OVER w AS s1,
           lead(time_s) OVER w AS t1
    FROM straight
    WINDOW w AS (PARTITION BY fid, radar ORDER BY s_fit)
),
seg_ok AS (
    SELECT * FROM seg WHERE s1 IS NOT NULL AND s1 > s0
),
probe AS (
    SELECT p.fid, p.radar AS radar_p, q.radar AS radar_q, p.time_s, p.along_m
    FROM track_points p
    JOIN fit q ON q.fid = p.fid AND q.radar <> p.radar
    SEMI JOIN fit f ON f.fid = p.fid AND f.radar = p.radar
),
matched AS (
    SELECT pr.fid, pr.radar_p, pr.radar_q,
           pr.time_s - (sg.t0 + (sg.t1 - sg.t0) * (pr.along_m - sg.s0) / (sg.s1 - sg.s0)) AS dt
    FROM probe pr
    ASOF JOIN seg_ok sg
      ON sg.fid = pr.fid AND sg.radar = pr.radar_q AND pr.along_m >= sg.s0
    WHERE pr.along_m <= sg.s1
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
