"""Export a run's result tables as files: Parquet for every table, CSV for the biases."""
from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pipeline.errors import InputError
from pipeline.store.db import connect

RESULT_TABLES = ("radar_bias", "radar_noise", "radar_time_offset", "pair_time_offset", "fragment",
                 "fragment_radar", "alignment_pair", "run_iterations", "alerts")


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


def export_run(db_path, outdir: Path, run_id: int | None = None) -> list[Path]:
    """Write ``run<ID>_<table>.parquet`` for every result table and ``run<ID>_radar_bias.csv``."""
    outdir = Path(outdir)
    run_id, tables = read_run(db_path, run_id)
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    for table, data in tables.items():
        path = outdir / f"run{run_id}_{table}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(data, tmp)
        tmp.replace(path)
        written.append(path)
        if table == "radar_bias":
            csv_path = outdir / f"run{run_id}_radar_bias.csv"
            pacsv.write_csv(data, csv_path)
            written.append(csv_path)
    return written
