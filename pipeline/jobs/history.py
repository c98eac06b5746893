"""Each radar's biases and clock offset over the successful runs."""
from __future__ import annotations

import pyarrow as pa

from pipeline.store import sqlfiles
from pipeline.errors import InputError
from pipeline.store.db import connect


def bias_history(db_path, radar: str | None = None) -> pa.Table:
    """Rows of the radar_bias_history view (plus changes since the radar's previous
    run), optionally for one radar; grouped by radar, oldest run first.

    A radar that is not in the sites table is an :class:`InputError`.
    """
    con = connect(db_path, read_only=True)
    try:
        if radar is not None:
            known = [r[0] for r in con.execute("SELECT radar_id FROM sites ORDER BY radar_id").fetchall()]
            if radar not in known:
                raise InputError(f"--radar {radar}: no such radar in {db_path} "
                                 f"(radars: {', '.join(known) or 'none'})")
        return con.sql(sqlfiles.load("jobs/history"), params={"radar": radar}).to_arrow_table()
    finally:
        con.close()
