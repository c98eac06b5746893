"""Plain-text summaries of a run for the terminal."""
from __future__ import annotations

from . import sqlfiles
from .query import format_rows
from .store import connect


def bias_summary(db_path, run_id: int) -> str:
    """The run's biases and clock offsets as a text table."""
    con = connect(db_path, read_only=True)
    try:
        rel = con.execute(sqlfiles.load("run/summary"), {"run_id": run_id})
        cols = [d[0] for d in rel.description]
        rows = rel.fetchall()
        status = con.execute(sqlfiles.load("run/status"), {"run_id": run_id}).fetchall()[0]
    finally:
        con.close()
    head = (f"run {run_id}: {status[0]}, {status[1]} iterations, "
            f"{'converged' if status[2] else 'NOT converged'}, {status[3]} fragments used, {status[4]} plots\n")
    return head + format_rows(cols, rows)
