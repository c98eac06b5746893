-- Produces: the temp view plots, which on the run's connection takes the place
-- of the store's table (temp objects are found first): the same rows and
-- columns, with altitude_m of a pressure-only plot set to its aircraft's
-- interpolated ADS-B geometric height (adsb_plot_heights) where there is one,
-- so that plot_height_m and every plot query of the run place it there; the
-- other pressure-only plots keep altitude_m NULL and the height model.
-- (aircraft_key, time) is unique in adsb_plot_heights: the join adds no rows.
CREATE OR REPLACE TEMP VIEW plots AS
SELECT p.* REPLACE (coalesce(p.altitude_m, h.height_m) AS altitude_m)
FROM {store_plots} p          -- the store's table by its full name (quoted)
LEFT JOIN adsb_plot_heights h
  ON p.altitude_m IS NULL AND h.aircraft_key = upper(trim(p.aircraft_id)) AND h.time = p.time;
