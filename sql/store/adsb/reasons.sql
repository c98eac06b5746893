-- Produces: (reason, count) of the rows of adsb_checked that were refused, most frequent first.
SELECT reason, count(*) FROM adsb_checked WHERE reason IS NOT NULL GROUP BY reason ORDER BY 2 DESC, 1;
