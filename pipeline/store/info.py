"""What a store holds, for `radalign info`: schema and storage versions, counts, the latest run."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from pipeline.store import sqlfiles
from pipeline.store.db import connect, schema_version, storage_format


@dataclass
class StoreInfo:
    path: str
    schema_version: int
    storage_version_number: int        # from the file header
    readable_by_duckdb: str            # oldest DuckDB release line that opens the file, e.g. "v1.4"
    created_by_duckdb: str             # DuckDB version that created the file
    n_plots: int
    n_rejected_plots: int
    n_files: int
    n_sites: int
    n_runs: int
    n_successful_runs: int
    first_plot_time: object            # naive UTC datetime, or None
    last_plot_time: object
    latest_run_id: int | None          # newest run of any status
    latest_run_status: str | None
    latest_run_started_at: object
    latest_run_finished_at: object
    latest_run_message: str | None
    latest_successful_run_id: int | None   # the run the latest_* views show

    def as_dict(self) -> dict:
        return asdict(self)


def store_info(db_path: str | Path, *, wait_s: float = 10.0) -> StoreInfo:
    """Read the store's versions and counts through a read-only connection."""
    fmt = storage_format(db_path) if Path(db_path).exists() else None
    con = connect(db_path, read_only=True, wait_s=wait_s)
    try:
        counts = con.execute(sqlfiles.load("store/info_counts")).fetchall()[0]
        latest = con.execute(sqlfiles.load("store/info_latest_run")).fetchall()[0]
        version = schema_version(con)
    finally:
        con.close()
    return StoreInfo(str(db_path), version, fmt.version_number, fmt.readable_by, fmt.created_by,
                     *counts, *latest)


def format_info(info: StoreInfo) -> str:
    """The info as "key: value" lines."""
    width = max(len(k) for k in info.as_dict())
    return "".join(f"{k.ljust(width)}  {'' if v is None else v}\n" for k, v in info.as_dict().items())
