-- Produces nothing: limits this connection's DuckDB to $threads threads (a backfill day on a
-- Dask worker: the worker's share of the machine's cores, not all of them).
SET threads = $threads
