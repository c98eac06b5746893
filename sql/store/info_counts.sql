-- Produces: one row of counts for `radalign info`: stored and rejected plots,
-- loaded files, radar sites, runs (all and successful).
SELECT (SELECT count(*) FROM plots)                              AS n_plots,
       (SELECT count(*) FROM rejected_plots)                     AS n_rejected_plots,
       (SELECT count(*) FROM ingested_files)                     AS n_files,
       (SELECT count(*) FROM sites)                              AS n_sites,
       (SELECT count(*) FROM runs)                               AS n_runs,
       (SELECT count(*) FROM runs WHERE status = 'success')      AS n_successful_runs,
       (SELECT min(time) FROM plots)                             AS first_plot_time,
       (SELECT max(time) FROM plots)                             AS last_plot_time;
