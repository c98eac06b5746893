"""The embedded DuckDB store: everything that opens, fills or reads the database file.

Entry points: :func:`pipeline.store.db.connect` (open, migrate, lock, Ctrl-C),
:func:`pipeline.store.ingest.ingest` (plot archives and sites in, all checked
before anything is written), :func:`pipeline.store.query.query_reader`
(read-only ad-hoc SQL, streamed; what it lets through is decided in
``sqlguard``), :func:`pipeline.store.info.store_info` (versions and counts).
``sites`` reads and writes the radar sites; ``sqlfiles`` loads the named SQL
files under ``sql/``.
"""

# Here, not in ``db``, so that the command line can show it without importing DuckDB.
DEFAULT_DB = "radalign.duckdb"
