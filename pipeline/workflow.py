"""Jobs: a run with settings from defaults < workflow file < command line."""
from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from . import run as run_mod
from .settings import RunSettings
from .store import DEFAULT_DB


@dataclass
class JobOutcome:
    db_path: str
    run_id: int
    alerts: list[str] = field(default_factory=list)


def run_job(workflow: Path | None, *, db: str | None = None, date: dt.date | None = None,
            overrides: dict | None = None, log: Callable[[str], None] = print) -> JobOutcome:
    """Run the pipeline once with the merged settings."""
    values = dict(overrides or {})
    if date is not None and "time_from" not in values and "time_to" not in values:
        start = dt.datetime(date.year, date.month, date.day)
        values["time_from"] = start
        values["time_to"] = start + dt.timedelta(days=1)
    settings = RunSettings.from_dict(values, source="command line")
    db_path = db or DEFAULT_DB
    result = run_mod.run(db_path, settings, log=log)
    return JobOutcome(str(db_path), result.run_id)
