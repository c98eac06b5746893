-- Produces: per (fragment, radar pair a < b) the sums of the along-track time
-- differences of method stage 4: for every plot of a, the time at which b's
-- track passed the same along-track position (linear interpolation on b's
-- segment k..k+1 that the plot falls on), dt = t_a - that; and the same for b's
-- plots against a.  Columns: fid, radar_a, radar_b, sum_ab, n_ab, sum_ba, n_ba.
-- The pair's offset (a relative to b) in that fragment is
-- (sum_ab - sum_ba) / (n_ab + n_ba).  Reads the registered table track_points
-- (fid, radar, time_s, along_m) of straight, corrected fragments.
WITH seg AS (
    SELECT fid, radar,
           along_m AS s0, time_s AS t0,
           lead(along_m) OVER w AS s1,
           lead(time_s)  OVER w AS t1
    FROM track_points
    WINDOW w AS (PARTITION BY fid, radar ORDER BY along_m)
),
seg_ok AS (
    SELECT * FROM seg WHERE s1 IS NOT NULL AND s1 > s0
),
radars AS (
    SELECT DISTINCT fid, radar FROM track_points
),
probe AS (
    SELECT p.fid, p.radar AS radar_p, q.radar AS radar_q, p.time_s, p.along_m
    FROM track_points p
    JOIN radars q ON q.fid = p.fid AND q.radar <> p.radar
),
matched AS (
    SELECT pr.fid, pr.radar_p, pr.radar_q,
           pr.time_s - (sg.t0 + (sg.t1 - sg.t0) * (pr.along_m - sg.s0) / (sg.s1 - sg.s0)) AS dt
    FROM probe pr
    ASOF JOIN seg_ok sg
      ON sg.fid = pr.fid AND sg.radar = pr.radar_q AND pr.along_m >= sg.s0
    WHERE pr.along_m <= sg.s1
)
SELECT fid,
       least(radar_p, radar_q)    AS radar_a,
       greatest(radar_p, radar_q) AS radar_b,
       sum(dt)   FILTER (WHERE radar_p < radar_q) AS sum_ab,
       count(dt) FILTER (WHERE radar_p < radar_q) AS n_ab,
       sum(dt)   FILTER (WHERE radar_p > radar_q) AS sum_ba,
       count(dt) FILTER (WHERE radar_p > radar_q) AS n_ba
FROM matched
GROUP BY ALL
HAVING count(*) > 0;
