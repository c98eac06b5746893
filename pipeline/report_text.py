"""Plain-text summaries of a run for the terminal."""
from __future__ import annotations

from .query import format_rows
from .store import connect


def bias_summary(db_path, run_id: int) -> str:
    """The run's biases and clock offsets as a text table."""
    con = connect(db_path, read_only=True)
    try:
        rel = con.execute(
            "SELECT b.radar_id, b.estimable, round(b.azimuth_bias_deg, 5) AS azimuth_bias_deg, "
            "round(b.azimuth_bias_sigma_deg, 5) AS az_sigma_deg, round(b.range_bias_m, 2) AS range_bias_m, "
            "round(b.range_bias_sigma_m, 2) AS range_sigma_m, round(t.time_offset_s, 4) AS time_offset_s, "
            "round(t.time_offset_sigma_s, 4) AS time_sigma_s, b.n_fragments, b.reason "
            "FROM radar_bias b LEFT JOIN radar_time_offset t USING (run_id, radar_id) "
            "WHERE b.run_id = ? ORDER BY b.radar_id", [run_id])
        cols = [d[0] for d in rel.description]
        rows = rel.fetchall()
        status = con.execute("SELECT status, n_iterations, converged, n_fragments_used, n_plots FROM runs "
                             "WHERE run_id = ?", [run_id]).fetchall()[0]
    finally:
        con.close()
    head = (f"run {run_id}: {status[0]}, {status[1]} iterations, "
            f"{'converged' if status[2] else 'NOT converged'}, {status[3]} fragments used, {status[4]} plots\n")
    return head + format_rows(cols, rows)
