-- Produces: every plot archive loaded into the store (path, format, rows read,
-- stored and rejected, load time), oldest first; shown when a run recorded no
-- input file list of its own.
SELECT path, format, size_bytes, rows_read, rows_stored, rows_rejected, ingested_at
FROM ingested_files
ORDER BY file_id;
