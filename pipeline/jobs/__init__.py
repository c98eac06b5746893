"""Jobs around a run: declarative workflows, alerts, history and exports.

Entry point: :func:`pipeline.jobs.workflow.run_job` (ingest -> run ->
alerts -> export -> report, from a TOML job file).  ``alerts`` compares a run
with the previous one; ``history`` is each radar's run-by-run record;
``export`` writes a run's result tables as files.
"""
