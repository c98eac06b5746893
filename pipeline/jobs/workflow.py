"""Jobs: ingest -> run -> alerts -> export/report, from a workflow file (TOML).

A workflow file (``workflows/*.toml``) describes a job that a scheduler runs,
e.g. every night on the previous day's archives::

    [job]
    name = "nightly"
    database = "radalign.duckdb"          # relative to this file's folder

    [inputs]
    plots = ["archive/{date}/*.parquet"]  # globs; {date} or {date:%Y%m%d}
    sites = "sites.csv"
    date = "yesterday"                    # "yesterday", "today" or YYYY-MM-DD (UTC)

    [settings]                            # any RunSettings key
    estimator = "robust"
    reference = "adsb"                    # biases and absolute clock offsets tied to ADS-B

    [outputs]
    export_dir = "exports/{date}"
    cat063 = "exports/{date}.ast"         # the biases as ASTERIX CAT063
    report = "reports/{date}.html"

    [alerts]
    azimuth_deg = 0.01
    range_m = 10.0
    time_offset_s = 0.02

Relative paths are taken from the workflow file's folder.  Every section and
key is checked; an error names the file, the section and the key.

Settings precedence: command line > workflow file > defaults.  A date (from
``--date`` or ``[inputs] date``) selects the plots of ``[date 00:00, date+1
00:00)`` UTC, at the level where it was given: explicit ``time_from`` /
``time_to`` at the same or a higher level win over it.
"""
from __future__ import annotations

import datetime as dt
import glob
import importlib.util
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from pipeline.jobs import alerts as alerts_mod
from pipeline import run as run_mod
from pipeline.errors import InputError
from pipeline.settings import RunSettings, parse_time
from pipeline.store.db import DEFAULT_DB

SECTIONS = ("job", "inputs", "settings", "outputs", "alerts")
JOB_KEYS = ("name", "description", "database")
INPUT_KEYS = ("plots", "sites", "date", "update_sites")
OUTPUT_KEYS = ("export_dir", "cat063", "report")

_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")


@dataclass
class Workflow:
    """A parsed, validated workflow file (paths still carry their placeholders)."""

    path: Path
    name: str
    description: str | None = None
    database: str | None = None
    plots: list[str] = field(default_factory=list)
    sites: str | None = None
    date: str | dt.date | None = None
    update_sites: bool = False
    settings: dict = field(default_factory=dict)
    export_dir: str | None = None
    cat063: str | None = None
    report: str | None = None
    alerts: alerts_mod.Thresholds = field(default_factory=alerts_mod.Thresholds)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def resolve(self, text: str, date: dt.date | None, key: str) -> Path:
        """A path of the file with ``{date}`` filled in, relative to the file's folder."""
        path = Path(expand_placeholders(text, date, f"{self.path}: {key}"))
        return path if path.is_absolute() else self.folder / path


@dataclass
class JobOutcome:
    db_path: str
    run_id: int
    alerts: list[str] = field(default_factory=list)
    alert_rows: list[alerts_mod.Alert] = field(default_factory=list)
    settings: RunSettings | None = None
    date: dt.date | None = None
    input_files: list[str] = field(default_factory=list)
    exported: list[Path] = field(default_factory=list)
    report: Path | None = None
    fail_on_alert: bool = False
    summary: str | None = None     # the run's biases and clock offsets as text (results.bias_summary)


# ---------------------------------------------------------------- reading

def _expect(value, kind, where: str, what: str):
    if kind is str and not isinstance(value, str):
        raise InputError(f"{where} must be {what}, got {value!r}")
    if kind is bool and not isinstance(value, bool):
        raise InputError(f"{where} must be true or false, got {value!r}")
    return value


def load_workflow(path: str | Path) -> Workflow:
    """Read and check a workflow file; InputError names the file, section and key."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"workflow file {path}: no such file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"workflow file {path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"workflow file {path}: not UTF-8 text: {exc}") from None
    for key, value in data.items():
        if key not in SECTIONS:
            raise InputError(f"{path}: unknown section [{key}] (known: {', '.join(SECTIONS)})")
        if not isinstance(value, dict):
            raise InputError(f"{path}: '{key}' must be a section [{key}], got {value!r}")

    def section(name: str, known: tuple[str, ...] | None) -> dict:
        sec = data.get(name, {})
        if known is not None:
            for key in sec:
                if key not in known:
                    raise InputError(f"{path}: unknown key '{key}' in [{name}] (known: {', '.join(known)})")
        return sec

    job, inputs, outputs = section("job", JOB_KEYS), section("inputs", INPUT_KEYS), section("outputs", OUTPUT_KEYS)
    wf = Workflow(path=path.resolve(), name=path.stem)
    if "name" in job:
        wf.name = _expect(job["name"], str, f"{path}: [job] name", "text")
    if "description" in job:
        wf.description = _expect(job["description"], str, f"{path}: [job] description", "text")
    if "database" in job:
        wf.database = _expect(job["database"], str, f"{path}: [job] database", "a path")

    plots = inputs.get("plots", [])
    if isinstance(plots, str):
        plots = [plots]
    if not isinstance(plots, list) or not all(isinstance(p, str) and p for p in plots):
        raise InputError(f"{path}: [inputs] plots must be a glob or a list of globs, got {plots!r}")
    wf.plots = plots
    if "sites" in inputs:
        wf.sites = _expect(inputs["sites"], str, f"{path}: [inputs] sites", "a path")
    if "update_sites" in inputs:
        wf.update_sites = _expect(inputs["update_sites"], bool, f"{path}: [inputs] update_sites", "")
    if "date" in inputs:
        value = inputs["date"]
        if isinstance(value, dt.datetime) or not isinstance(value, (str, dt.date)):
            raise InputError(f"{path}: [inputs] date must be \"yesterday\", \"today\" or a date "
                             f"YYYY-MM-DD, got {value!r}")
        resolve_date(value, f"{path}: [inputs] date")      # checked now, resolved when run
        wf.date = value
    for key in OUTPUT_KEYS:
        if key in outputs:
            setattr(wf, key, _expect(outputs[key], str, f"{path}: [outputs] {key}", "a path"))

    wf.settings = dict(section("settings", None))
    try:
        RunSettings.from_dict(wf.settings, source=f"{path}: [settings]")   # names a bad key or value
    except InputError as exc:
        if f"{path}:" in str(exc):
            raise
        raise InputError(f"{path}: [settings] {exc}") from None
    wf.alerts = alerts_mod.Thresholds.from_dict(section("alerts", None), source=f"{path}: [alerts]")

    # Placeholders: only {date}; check their spelling now, not at 2 a.m.
    texts = [("[inputs] plots", p) for p in wf.plots]
    texts += [(f"[{s}] {k}", getattr(wf, k)) for s, k in
              (("inputs", "sites"), ("job", "database"), ("outputs", "export_dir"), ("outputs", "cat063"),
               ("outputs", "report"))
              if getattr(wf, k)]
    for key, text in texts:
        expand_placeholders(text, dt.date(2000, 1, 1), f"{path}: {key}")
    return wf


def resolve_date(value, what: str = "date") -> dt.date:
    """'yesterday', 'today' (UTC), a date or an ISO date text -> a date."""
    if isinstance(value, dt.datetime):
        return parse_time(value, what).date()
    if isinstance(value, dt.date):
        return value
    text = str(value).strip()
    today = dt.datetime.now(dt.timezone.utc).date()
    if text.lower() == "today":
        return today
    if text.lower() == "yesterday":
        return today - dt.timedelta(days=1)
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise InputError(f"{what}: {text!r} is not a date: expected YYYY-MM-DD, \"today\" or "
                         f"\"yesterday\"") from None


def expand_placeholders(text: str, date: dt.date | None, what: str) -> str:
    """Fill ``{date}`` (YYYY-MM-DD) and ``{date:FORMAT}`` (strftime) in ``text``."""
    def repl(m: re.Match) -> str:
        name, _, fmt = m.group(1).partition(":")
        if name != "date":
            raise InputError(f"{what}: unknown placeholder {{{m.group(1)}}} in {text!r} "
                             f"(only {{date}} or {{date:FORMAT}})")
        if date is None:
            raise InputError(f"{what}: {text!r} uses {{date}} but no date is given "
                             f"(use --date YYYY-MM-DD or set [inputs] date)")
        return date.strftime(fmt) if fmt else date.isoformat()
    return _PLACEHOLDER.sub(repl, text)


def day_window(date: dt.date) -> dict:
    """time_from/time_to of one UTC day: [date 00:00, date+1 00:00)."""
    start = dt.datetime(date.year, date.month, date.day)
    return {"time_from": start, "time_to": start + dt.timedelta(days=1)}


def merge_settings(workflow: Workflow | None, overrides: dict | None = None, *,
                   cli_date: dt.date | None = None, workflow_date: dt.date | None = None) -> RunSettings:
    """Defaults < workflow (its date window, then its [settings]) < command line (--date, then options)."""
    values: dict = {}
    if workflow_date is not None:
        values.update(day_window(workflow_date))
    if workflow is not None:
        values.update(workflow.settings)
    if cli_date is not None:
        values.update(day_window(cli_date))
    values.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return RunSettings.from_dict(values, source="settings")


def expand_inputs(patterns: list[str], what: str) -> list[Path]:
    """Files matching the globs (a literal path must exist); at least one file in all."""
    files: list[Path] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            files.extend(Path(m) for m in sorted(glob.glob(pattern, recursive=True)) if os.path.isfile(m))
        elif Path(pattern).is_file():
            files.append(Path(pattern))
        else:
            raise InputError(f"{what}: {pattern}: no such file")
    if not files:
        raise InputError(f"{what}: no file matches {', '.join(patterns)}")
    seen, unique = set(), []
    for f in files:
        if f.resolve() not in seen:
            seen.add(f.resolve())
            unique.append(f)
    return unique


# ---------------------------------------------------------------- running

def run_job(workflow: str | Path | Workflow | None, *, db: str | Path | None = None,
            date: dt.date | str | None = None, overrides: dict | None = None,
            log: Callable[[str], None] = print, progress: run_mod.ProgressFactory | None = None,
            fail_on_alert: bool | None = None) -> JobOutcome:
    """Run one job: ingest the inputs, run, check alerts, write the outputs.

    ``db``, ``date`` and ``overrides`` (RunSettings keys) come from the command
    line and win over the workflow file.  Without a workflow this is a plain
    run on the store (with the default alert thresholds).
    """
    wf = workflow if isinstance(workflow, Workflow) or workflow is None else load_workflow(workflow)
    cli_date = resolve_date(date, "--date") if date is not None else None
    wf_date = resolve_date(wf.date, f"{wf.path}: [inputs] date") if wf is not None and wf.date is not None \
        else None
    the_date = cli_date or wf_date
    settings = merge_settings(wf, overrides, cli_date=cli_date, workflow_date=wf_date)

    if db is not None:
        db_path = Path(db)
    elif wf is not None and wf.database:
        db_path = wf.resolve(wf.database, the_date, "[job] database")
    else:
        db_path = Path(DEFAULT_DB)

    input_files: list[Path] = []
    if wf is not None:
        log(f"job {wf.name}" + (f" for {the_date.isoformat()}" if the_date else "") + f": database {db_path}")
        if wf.plots:
            patterns = [str(wf.resolve(p, the_date, "[inputs] plots")) for p in wf.plots]
            input_files = expand_inputs(patterns, f"{wf.path}: [inputs] plots")
        sites = wf.resolve(wf.sites, the_date, "[inputs] sites") if wf.sites else None
        if sites is not None and not sites.is_file():
            raise InputError(f"{wf.path}: [inputs] sites: {sites}: no such file")
        if input_files or sites is not None:
            _ingest(db_path, input_files, sites, the_date, wf.update_sites, log)

    thresholds = wf.alerts if wf is not None else alerts_mod.Thresholds()
    # Alerts are checked on the run's last connection to the file (no opening of their own).
    result = run_mod.run(db_path, settings, workflow=str(wf.path) if wf is not None else None,
                         input_files=[str(p.resolve()) for p in input_files] or None,
                         log=log, progress=progress, alerts=thresholds if thresholds.enabled else None)
    found: list[alerts_mod.Alert] = result.alerts or []
    outcome = JobOutcome(str(db_path), result.run_id, [a.message for a in found], found, settings,
                         the_date, [str(p) for p in input_files],
                         fail_on_alert=fail_on_alert if fail_on_alert is not None else thresholds.fail_on_alert,
                         summary=result.summary)

    if wf is not None and wf.export_dir:
        from pipeline.jobs import export as export_mod
        outdir = wf.resolve(wf.export_dir, the_date, "[outputs] export_dir")
        outcome.exported = export_mod.export_run(db_path, outdir, result.run_id)
        log(f"exported run {result.run_id} to {outdir} ({len(outcome.exported)} files)")
    if wf is not None and wf.cat063:
        from pipeline.jobs import export as export_mod
        target = wf.resolve(wf.cat063, the_date, "[outputs] cat063")
        outcome.exported.append(export_mod.export_cat063(db_path, target, result.run_id,
                                                         on_warning=lambda t: log(f"CAT063: {t}")))
        log(f"wrote CAT063 sensor status reports {target}")
    if wf is not None and wf.report:
        target = wf.resolve(wf.report, the_date, "[outputs] report")
        if importlib.util.find_spec("pipeline.report.page") is None:
            log(f"report {target} skipped: this radalign has no report module")
        else:
            from pipeline import report as report_mod
            target.parent.mkdir(parents=True, exist_ok=True)
            outcome.report = Path(report_mod.write_report(db_path, target, result.run_id))
            log(f"wrote report {outcome.report}")
    return outcome


def _ingest(db_path: Path, files: list[Path], sites: Path | None, date: dt.date | None,
            update_sites: bool, log: Callable[[str], None]) -> None:
    from pipeline.store import ingest as ingest_mod

    def report(res):
        if res.status == "already ingested":
            log(f"{res.path}: already ingested (file {res.file_id})")
        elif res.warning:
            log(f"Warning: {res.warning}")
        else:
            log(f"{res.path}: {res.rows_stored} plots stored, {res.rows_rejected} rejected")

    db_path.parent.mkdir(parents=True, exist_ok=True)
    summary = ingest_mod.ingest(db_path, [glob.escape(str(f)) for f in files], sites, date=date,
                                update_sites=update_sites, on_file=report)
    log(f"ingest: {summary.rows_stored} plots stored, {summary.rows_rejected} rejected, "
        f"{len(summary.files)} files")
