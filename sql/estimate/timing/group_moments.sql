-- Produces: per (fragment, radar) the power sums of method stage 4's joint
-- along-track fit: fid, radar, n (plots), t1..t6 = sum u^k with u the plot's
-- time stamp minus the fragment's centre time $t_centre_s (s), s0..s3 =
-- sum along_m * u^k (m s^k), ss = sum along_m^2 (m^2).
-- Why sums: the fit (pipeline/estimate/timing_fit.py) models every radar's
-- plots of a fragment as one along-track motion s(u - d_r), a polynomial of
-- degree <= 3 in the true time shared by all radars (constant acceleration
-- and more), shifted by the radar's clock offset d_r.  Its normal equations
-- and residuals need only these sums, shifted by d_r with the binomial
-- theorem, so the plots are read once.
-- The run computes the same sums in numpy, block by block on the alignment's
-- plot blocks (pipeline/estimate/timing.py track_moments), without a table of
-- points; this query is their definition on a table of points, used by the
-- tests (synthetic tracks, and the check of track_moments against it).
-- Reads the registered table track_points (fid, radar, time_s from the
-- fragment start, along_m) of the used groups of straight, corrected fragments.
WITH p AS (
    SELECT fid, radar, time_s - $t_centre_s AS u, along_m AS s
    FROM track_points
)
SELECT fid, radar, count(*) AS n,
       sum(u) AS t1, sum(u * u) AS t2, sum(u * u * u) AS t3,
       sum(u * u * u * u) AS t4, sum(u * u * u * u * u) AS t5, sum(u * u * u * u * u * u) AS t6,
       sum(s) AS s0, sum(s * u) AS s1, sum(s * u * u) AS s2, sum(s * u * u * u) AS s3,
       sum(s * s) AS ss
FROM p
GROUP BY fid, radar
HAVING count(*) >= $min_plots
ORDER BY fid, radar;
