"""The date-partitioned plot archive a backfill reads: ``.../date=YYYY-MM-DD/*.parquet``.

Entry points: :func:`files_by_day` (a glob -> the files of each day, from the
``date=`` folder each file sits in) and :func:`write_daily_archive` (the
simulator's plots written as such an archive, for tests and benchmarks).
"""
from __future__ import annotations

import datetime as dt
import glob
import os
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from pipeline.errors import InputError

_PARTITION = re.compile(r"^date=(\d{4}-\d{2}-\d{2})$")
US_PER_DAY = 86_400 * 1_000_000


def day_of_path(path: Path) -> dt.date | None:
    """The date of the innermost ``date=YYYY-MM-DD`` folder of ``path``, None if there is none."""
    for part in reversed(Path(path).parent.parts):
        m = _PARTITION.match(part)
        if m:
            try:
                return dt.date.fromisoformat(m.group(1))
            except ValueError:
                raise InputError(f"{path}: folder {part!r} is not a valid date") from None
    return None


def files_by_day(pattern: str) -> dict[dt.date, list[Path]]:
    """The files matching ``pattern`` grouped by their partition's day (absolute, sorted).

    Absolute paths, because the workers that read them need not share the
    client's working folder (on a cluster they see the same shared storage).
    """
    matches = sorted(m for m in glob.glob(pattern, recursive=True) if os.path.isfile(m))
    if not matches:
        raise InputError(f"--plots {pattern}: no file matches this pattern")
    out: dict[dt.date, list[Path]] = {}
    for m in matches:
        day = day_of_path(Path(m))
        if day is None:
            raise InputError(f"{m}: not in a date=YYYY-MM-DD folder (a backfill archive is "
                             f"partitioned by day: .../date=2026-01-15/*.parquet)")
        out.setdefault(day, []).append(Path(m).resolve())
    return out


def write_daily_archive(outdir: str | Path, first_day: dt.date, n_days: int, *, hours_per_day: float = 0.2,
                        seed: int = 1, **config) -> dict[dt.date, list[Path]]:
    """Simulate ``n_days`` days of one radar network into ``outdir/date=YYYY-MM-DD/``.

    Every day has the same radars (sites, biases, clocks: those of ``seed``)
    and its own traffic and noise (seed ``seed + k`` on day k), starting at
    00:00 UTC.  Plots are split by the UTC date of their time stamp, as an
    archive is: a radar whose clock runs behind puts the first plots of a day
    into the previous day's folder.  ``outdir/sites.csv`` and
    ``outdir/truth.json`` (the network's truth) are written too.
    """
    from pipeline.sim import Scenario, ScenarioConfig

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    base = Scenario(ScenarioConfig(seed=seed, hours=hours_per_day,
                                   start_time=dt.datetime(first_day.year, first_day.month, first_day.day,
                                                          tzinfo=dt.timezone.utc), **config))
    pacsv.write_csv(base.sites, outdir / "sites.csv")
    import json
    (outdir / "truth.json").write_text(json.dumps(base.truth, indent=2) + "\n")
    written: dict[dt.date, list[Path]] = {}
    for k in range(n_days):
        day = first_day + dt.timedelta(days=k)
        start = dt.datetime(day.year, day.month, day.day, tzinfo=dt.timezone.utc)
        scenario = Scenario(ScenarioConfig(seed=seed + k, hours=hours_per_day, start_time=start, **config))
        scenario.radars = base.radars          # the same network every day
        writers: dict[dt.date, pq.ParquetWriter] = {}
        try:
            for table in scenario.iter_plot_chunks():
                _write_by_day(table, outdir, f"sim-{day.isoformat()}.parquet", writers, written)
        finally:
            for w in writers.values():
                w.close()
    return written


def _write_by_day(table: pa.Table, outdir: Path, name: str, writers: dict, written: dict) -> None:
    """Append a chunk's rows to the file ``name`` of each day its time stamps fall on."""
    t_us = table["time"].cast(pa.timestamp("us", tz="UTC")).cast(pa.int64()).to_numpy()
    day_index = t_us // US_PER_DAY
    for d in np.unique(day_index):
        day = dt.date(1970, 1, 1) + dt.timedelta(days=int(d))
        if day not in writers:
            folder = outdir / f"date={day.isoformat()}"
            folder.mkdir(parents=True, exist_ok=True)
            writers[day] = pq.ParquetWriter(folder / name, table.schema)
            written.setdefault(day, []).append(folder / name)
        writers[day].write_table(table.filter(pa.array(day_index == d)))
