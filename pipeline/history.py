"""Each radar's biases and clock offset over the successful runs."""
from __future__ import annotations

from . import sqlfiles
from .store import connect


def bias_history(db_path, radar: str | None = None) -> tuple[list[str], list[tuple]]:
    """Rows of the radar_bias_history view, optionally for one radar, oldest run first."""
    con = connect(db_path, read_only=True)
    try:
        rel = con.execute(sqlfiles.load("results/history"), {"radar": radar})
        return [d[0] for d in rel.description], rel.fetchall()
    finally:
        con.close()
