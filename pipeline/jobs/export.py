"""Export a run's result tables as files: Parquet for every table (:data:`RESULT_TABLES`),
CSV as well for the per-radar and per-parameter summaries (:data:`CSV_TABLES`: biases, the
height model, the residuals against ADS-B); or, with ``format="cat063"``, the biases as
ASTERIX CAT063 (:mod:`pipeline.jobs.cat063`)."""
from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pipeline.errors import InputError
from pipeline.store.db import connect

FORMATS = ("parquet", "cat063")
# Every table a run writes (pipeline.results.RESULT_TABLES, listed again here so that `export`
# does not import the estimation at start-up; a test keeps the two lists equal) and its alerts.
# adsb_residual has rows for --reference adsb runs only; the others' file is empty, with the columns.
RESULT_TABLES = ("radar_bias", "radar_noise", "radar_time_offset", "pair_time_offset", "fragment",
                 "fragment_radar", "alignment_pair", "run_iterations", "height_model",
                 "aircraft_range_offset", "adsb_residual", "alerts")
CSV_TABLES = ("radar_bias", "height_model", "adsb_residual")


def resolve_run(con, run_id: int | None) -> int:
    """The given run (which must have succeeded) or the latest successful one."""
    if run_id is None:
        rows = con.execute("SELECT max(run_id) FROM runs WHERE status = 'success'").fetchall()
        if not rows or rows[0][0] is None:
            raise InputError("no successful run in the database yet (run `radalign run`)")
        return int(rows[0][0])
    rows = con.execute("SELECT status FROM runs WHERE run_id = ?", [run_id]).fetchall()
    if not rows:
        raise InputError(f"no run {run_id} in the database")
    if rows[0][0] != "success":
        raise InputError(f"run {run_id} has status {rows[0][0]}: it has no results")
    return run_id


def run_tables(con, run_id: int) -> dict[str, pa.Table]:
    """Every result table's rows of one run, as Arrow tables (what export writes and the API returns)."""
    # Table names come from the fixed list; the run id is bound.
    return {table: con.sql(f"SELECT * FROM {table} WHERE run_id = ?", params=[run_id]).to_arrow_table()
            for table in RESULT_TABLES}


def read_run(db_path, run_id: int | None = None) -> tuple[int, dict[str, pa.Table]]:
    """(run id, result tables) of the given or the latest successful run, from a read-only connection."""
    con = connect(db_path, read_only=True)
    try:
        run_id = resolve_run(con, run_id)
        return run_id, run_tables(con, run_id)
    finally:
        con.close()


def export_cat063(db_path, path: Path, run_id: int | None = None, *, on_warning=None,
                  sac: int | None = None, sic: int | None = None) -> Path:
    """Write the run's (default: latest successful) CAT063 sensor status reports to ``path``.

    ``on_warning(text)`` receives each warning (a radar left out for want of
    SAC/SIC, a value clamped to its item's range); ``sac``/``sic`` override
    the run's ``cat063_sac``/``cat063_sic`` settings.
    """
    from pipeline.jobs.cat063 import write_cat063
    con = connect(db_path, read_only=True)
    try:
        run_id = resolve_run(con, run_id)
        result = write_cat063(con, Path(path), run_id, sac=sac, sic=sic)
    finally:
        con.close()
    for text in result.warnings:
        if on_warning:
            on_warning(text)
    return result.path


def export_run(db_path, outdir: Path, run_id: int | None = None, *, format: str = "parquet",
               on_warning=None, cat063_sac: int | None = None, cat063_sic: int | None = None) -> list[Path]:
    """Write ``run<ID>_<table>.parquet`` for every result table and ``run<ID>_<table>.csv`` for
    those of :data:`CSV_TABLES`; with ``format="cat063"``, ``run<ID>_cat063.ast`` (see
    :func:`export_cat063`).  Returns the paths written."""
    if format not in FORMATS:
        raise InputError(f"--format {format!r}: expected one of {', '.join(FORMATS)}")
    outdir = Path(outdir)
    if format == "cat063":
        con = connect(db_path, read_only=True)
        try:
            run_id = resolve_run(con, run_id)
        finally:
            con.close()
        return [export_cat063(db_path, outdir / f"run{run_id}_cat063.ast", run_id, on_warning=on_warning,
                              sac=cat063_sac, sic=cat063_sic)]
    run_id, tables = read_run(db_path, run_id)
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    for table, data in tables.items():
        path = outdir / f"run{run_id}_{table}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(data, tmp)
        tmp.replace(path)
        written.append(path)
        if table in CSV_TABLES:
            csv_path = outdir / f"run{run_id}_{table}.csv"
            tmp = csv_path.with_suffix(".csv.tmp")
            pacsv.write_csv(data, tmp)
            tmp.replace(csv_path)
            written.append(csv_path)
    return written
