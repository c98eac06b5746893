"""The `radalign` command line: parses options and calls library functions.

Library errors become ``Error: ...`` on stderr and an exit code: 1 the work
failed, 2 bad usage or input, 130 interrupted.  Each command imports the
library modules it calls when it runs, so that start-up (and ``--help``)
loads none of DuckDB, scipy or matplotlib.
"""
from __future__ import annotations

import datetime as dt
import functools
import os
import sys
from pathlib import Path
from typing import List, Optional

import typer

from pipeline.errors import InputError, RadalignError
from pipeline.store import DEFAULT_DB

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Calibrate surveillance radars against each other: biases and clock offsets.")

DbOption = typer.Option(DEFAULT_DB, "--db", help="DuckDB database file.")


# The Dask options shared by backfill and pooled runs (help prefixed by the command's own words).
def _sites_option(what: str):
    return typer.Option(None, "--sites", help=f"{what} (CSV or Parquet).")


def _scheduler_option(what: str):
    return typer.Option(None, "--scheduler", help=f"{what} to use, tcp://HOST:PORT (default: a local cluster).")


def _workers_option(help_text: str):
    return typer.Option(None, "--workers", help=help_text)


def _echo_err(text: str) -> None:
    typer.echo(text, err=True)


def handle_errors(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except RadalignError as exc:
            _echo_err(f"Error: {exc}")
            raise typer.Exit(exc.exit_code)
        except KeyboardInterrupt:
            _echo_err("Error: interrupted")
            raise typer.Exit(130)
    return wrapper


def _write_out(write) -> None:
    """Run ``write(stdout_bytes)``; a reader that stops early (``| head``) ends the command quietly, exit 0."""
    try:
        write(sys.stdout.buffer)
        sys.stdout.buffer.flush()
    except BrokenPipeError:
        # Python ignores SIGPIPE: without this, the flush at exit would fail once more.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        raise typer.Exit(0)


def _log(msg: str) -> None:
    _echo_err(msg)


def _parse_date(text: Optional[str]) -> Optional[dt.date]:
    if text is None:
        return None
    from pipeline.settings import parse_time
    return parse_time(text, "--date").date()


@app.command()
@handle_errors
def simulate(outdir: Path = typer.Argument(..., help="Folder for plots.parquet, sites.csv, truth.json."),
             seed: int = typer.Option(1, help="Random seed (same seed, same data)."),
             radars: int = typer.Option(12, help="Number of radars."),
             hours: float = typer.Option(1.0, help="Hours of traffic."),
             zone_km: Optional[float] = typer.Option(None, "--zone-km", help="Diameter of the area the radars "
                                                     "and traffic cover, km (default 1000)."),
             aircraft: Optional[int] = typer.Option(None, help="Aircraft airborne at any time."),
             outlier_fraction: Optional[float] = typer.Option(None, help="Fraction of gross outlier plots."),
             misassociation_fraction: Optional[float] = typer.Option(
                 None, help="Fraction of plots carrying another aircraft's id."),
             adsb: float = typer.Option(0.0, "--adsb", help="Share of the aircraft (0..1) that are ADS-B "
                                        "equipped: writes adsb.parquet for them."),
             realistic: bool = typer.Option(False, "--realistic", help=(
                 "Every real-world effect: pressure altitude in a warm, high-QNH atmosphere with "
                 "gradients, refraction, transponder delays (each option below overrides).")),
             pressure_altitude: Optional[bool] = typer.Option(
                 None, "--pressure-altitude/--geometric-altitude",
                 help="Plots carry pressure_altitude_ft (altitude_m NULL) instead of the height."),
             qnh_hpa: Optional[float] = typer.Option(None, help="Sea-level pressure of the atmosphere, hPa."),
             isa_deviation_k: Optional[float] = typer.Option(None, help="Temperature deviation from ISA, K."),
             refraction_n0: Optional[float] = typer.Option(
                 None, help="Surface refractivity, N-units (0: straight rays; --realistic: 315)."),
             transponder_sigma_m: Optional[float] = typer.Option(
                 None, help="Per-aircraft transponder range offset sigma, m (clipped to +-75 m)."),
             speed_change_fraction: Optional[float] = typer.Option(
                 None, help="Ground speeds vary by up to +- this fraction over minutes (--realistic: 0.04)."),
             climb_acceleration: Optional[float] = typer.Option(
                 None, help="Speed ramps in climbs/descents at 0.2 to this many m/s^2 (--realistic: 0.85)."),
             db: str = DbOption):
    """Simulate a radar network and its traffic (seeded, deterministic)."""
    from pipeline import sim
    kwargs = {"seed": seed, "n_radars": radars, "hours": hours, "realistic": realistic,
              "pressure_altitude": pressure_altitude, "refraction_n0": refraction_n0,
              "transponder_delay_sigma_m": transponder_sigma_m,
              "speed_change_fraction": speed_change_fraction, "climb_acceleration_mps2": climb_acceleration}
    kwargs["atmosphere"] = sim.atmosphere_of(realistic, qnh_hpa=qnh_hpa, isa_deviation_k=isa_deviation_k)
    if zone_km is not None:
        if not zone_km > 0:
            raise InputError(f"--zone-km must be > 0, got {zone_km}")
        kwargs["zone_km"] = zone_km
    if aircraft is not None:
        kwargs["n_aircraft_concurrent"] = aircraft
    if outlier_fraction is not None:
        kwargs["outlier_fraction"] = outlier_fraction
    if misassociation_fraction is not None:
        kwargs["misassociation_fraction"] = misassociation_fraction
    if not 0.0 <= adsb <= 1.0:
        raise InputError(f"--adsb {adsb}: a share of the aircraft, in [0, 1]")
    scenario = sim.simulate(outdir, adsb_fraction=adsb, **kwargs)
    typer.echo(f"wrote {scenario.plots.num_rows} plots of {radars} radars to {outdir}/plots.parquet, "
               f"sites.csv, truth.json" + (", adsb.parquet" if adsb > 0 else ""))


@app.command()
@handle_errors
def ingest(paths: List[str] = typer.Argument(..., help="Plot archives: Parquet, CSV, ASTERIX; globs allowed."),
           sites: Optional[Path] = typer.Option(None, "--sites", help="Radar sites (CSV or Parquet)."),
           date: Optional[str] = typer.Option(None, "--date", help="Recording date (UTC) for ASTERIX files "
                                               "whose framing carries none, YYYY-MM-DD."),
           update_sites: bool = typer.Option(False, "--update-sites", help="Replace stored sites that differ."),
           adsb: bool = typer.Option(False, "--adsb", help="The files are ADS-B reports (Parquet, CSV) for "
                                     "adsb_reports, not plots."),
           db: str = DbOption):
    """Load plot archives and radar sites into the database (idempotent per file)."""
    from pipeline import api

    def report(res):
        if res.status == "already ingested":
            typer.echo(f"{res.path}: already ingested (file {res.file_id}), nothing added")
        elif res.warning:
            _echo_err(f"Warning: {res.warning}")
        else:
            typer.echo(f"{res.path}: {res.rows_stored} plots stored, {res.rows_rejected} rejected")
            for reason, n in res.reasons.items():
                typer.echo(f"    rejected {n:>8}  {reason}")
            for note, n in res.notes.items():
                typer.echo(f"    skipped  {n:>8}  {note}")
            if res.adsb_stored or res.adsb_reasons:
                typer.echo(f"    ADS-B (CAT021): {res.adsb_stored} reports stored, "
                           f"{sum(res.adsb_reasons.values())} rejected")
                for reason, n in res.adsb_reasons.items():
                    typer.echo(f"    rejected {n:>8}  {reason}")

    if adsb:
        from pipeline.errors import InputError
        from pipeline.store import adsb as adsb_mod
        if sites is not None:
            raise InputError("--adsb files need no --sites: load the sites with the plots")

        def report_adsb(res):
            if res.status == "already ingested":
                typer.echo(f"{res.path}: already ingested (file {res.file_id}), nothing added")
                return
            if res.warning:
                _echo_err(f"Warning: {res.warning}")
                return
            typer.echo(f"{res.path}: {res.rows_stored} ADS-B reports stored, {res.rows_rejected} rejected")
            for reason, n in res.reasons.items():
                typer.echo(f"    rejected {n:>8}  {reason}")

        summary = adsb_mod.ingest_adsb(db, paths, on_file=report_adsb)
        typer.echo(f"total: {summary.rows_stored} ADS-B reports stored, {summary.rows_rejected} rejected, "
                   f"{len(summary.files)} files")
        return

    summary = api.ingest(db, paths, sites, date=_parse_date(date), update_sites=update_sites, on_file=report)
    typer.echo(f"total: {summary.rows_stored} plots stored, {summary.rows_rejected} rejected, "
               f"{len(summary.files)} files")


@app.command()
@handle_errors
def run(workflow: Optional[Path] = typer.Option(None, "--workflow", help="Workflow file (TOML): inputs, "
                                                "settings, outputs, alert thresholds."),
        date: Optional[str] = typer.Option(None, "--date", help="Day to process, YYYY-MM-DD, 'today' or "
                                           "'yesterday' (UTC): its plots and the workflow's {date} files."),
        time_from: Optional[str] = typer.Option(None, "--from", help="First plot time used (UTC, ISO)."),
        time_to: Optional[str] = typer.Option(None, "--to", help="Plots before this time are used (UTC, ISO)."),
        estimator: Optional[str] = typer.Option(None, help="robust (default) or paper."),
        time_reference: Optional[str] = typer.Option(None, "--time-reference",
                                                     help="Radar whose clock offset is pinned at zero."),
        reference: Optional[str] = typer.Option(None, "--reference",
                                                help="network (default) or adsb: tie biases and absolute "
                                                     "clock offsets to ADS-B (needs stored ADS-B reports)."),
        adsb_min_nacp: Optional[int] = typer.Option(None, "--adsb-min-nacp",
                                                    help="Lowest NACp of the ADS-B reports used (default 8)."),
        range_gain: Optional[bool] = typer.Option(None, "--range-gain/--no-range-gain",
                                                  help="Also estimate a range gain per radar."),
        max_iterations: Optional[int] = typer.Option(None, help="Iteration limit."),
        fail_on_alert: Optional[bool] = typer.Option(None, "--fail-on-alert/--no-fail-on-alert",
                                                     help="Exit 1 when an alert is raised "
                                                          "(default: fail_on_alert in the workflow's alerts section)."),
        db: Optional[str] = typer.Option(None, "--db", help=f"DuckDB database file (default: the workflow's "
                                         f"job database, else {DEFAULT_DB})."),
        pool_days: bool = typer.Option(False, "--pool-days", help="One solve over the days --from .. --to "
                                       "(midnights, --to exclusive) of a date-partitioned archive (--plots), "
                                       "the days on Dask."),
        plots: Optional[str] = typer.Option(None, "--plots", help="--pool-days: glob of the archive's Parquet "
                                            "files, in date=YYYY-MM-DD folders."),
        sites: Optional[Path] = _sites_option("--pool-days: radar sites"),
        scheduler: Optional[str] = _scheduler_option("--pool-days: Dask scheduler"),
        workers: Optional[int] = _workers_option("--pool-days: worker processes of the local cluster "
                                                 "(default: one per core, at most one per day)."),
        ):
    """Fragments, alignment, iterated bias solve and clock offsets: one run's results.

    With --workflow: ingest the inputs, run, check the alerts, write the outputs.
    Command-line options win over the workflow file, which wins over the defaults.
    With --pool-days: one run over many days of an archive, the days on Dask.
    """
    import threading
    # pyarrow (a fifth of a second to import) is first needed seconds from now: import it
    # and settle it without pandas on a thread, while the run's DuckDB work releases the GIL.
    threading.Thread(target=_arrow_without_pandas, name="radalign-arrow", daemon=True).start()
    from pipeline import api
    from pipeline.progress import terminal_progress
    from pipeline.settings import parse_time
    overrides = {k: v for k, v in {
        "time_from": parse_time(time_from, "--from") if time_from is not None else None,
        "time_to": parse_time(time_to, "--to") if time_to is not None else None,
        "estimator": estimator, "time_reference": time_reference,
        "reference": reference, "adsb_min_nacp": adsb_min_nacp,
        "estimate_range_gain": range_gain, "max_iterations": max_iterations}.items() if v is not None}
    pool_options = {"--plots": plots, "--sites": sites, "--scheduler": scheduler, "--workers": workers}
    if pool_days:
        _run_pooled(overrides, plots, sites, scheduler, workers, workflow, date, db)
        return
    given = [name for name, v in pool_options.items() if v is not None]
    if given:
        raise InputError(f"{', '.join(given)}: only with --pool-days")
    with terminal_progress() as prog:
        outcome = api.run(db, workflow=workflow, date=date, log=prog.log, progress=prog,
                          fail_on_alert=fail_on_alert, **overrides)
    typer.echo(outcome.summary)
    for alert in outcome.alerts:
        typer.echo(f"ALERT {alert}")
    if outcome.fail_on_alert and outcome.alerts:
        _echo_err(f"Error: {len(outcome.alerts)} alert(s) raised by run {outcome.run_id}")
        raise typer.Exit(1)


def _arrow_without_pandas() -> None:
    # pipeline.calibration itself is imported on pipeline.run's own thread (for API callers too).
    from pipeline.results import keep_pandas_out
    keep_pandas_out()


def _run_pooled(overrides: dict, plots, sites, scheduler, workers, workflow, date, db) -> None:
    """`radalign run --pool-days`: parse, call :func:`pipeline.jobs.pool.pooled_run`, print the biases."""
    from pipeline.jobs import pool
    from pipeline.progress import terminal_progress
    from pipeline.results import bias_summary
    from pipeline.settings import RunSettings
    if workflow is not None or date is not None:
        raise InputError("--pool-days takes --from and --to, not --workflow or --date")
    if plots is None:
        raise InputError("--pool-days needs --plots GLOB (the archive's date=YYYY-MM-DD/*.parquet files)")
    day_from, day_to = pool.days_of(overrides.pop("time_from", None), overrides.pop("time_to", None))
    db = db or DEFAULT_DB
    with terminal_progress() as prog:
        run_id = pool.pooled_run(db, day_from, day_to, plots, sites, RunSettings(**overrides),
                                 scheduler=scheduler, n_workers=workers, log=prog.log, progress=prog)
    typer.echo(bias_summary(db, run_id))


@app.command()
@handle_errors
def backfill(date_from: str = typer.Option(..., "--from", help="First day (UTC), YYYY-MM-DD."),
             date_to: str = typer.Option(..., "--to", help="Day after the last one (exclusive, as in run)."),
             plots: str = typer.Option(..., "--plots", help="Glob of the archive's Parquet files, in "
                                       "date=YYYY-MM-DD folders, e.g. 'archive/date=*/*.parquet'."),
             sites: Optional[Path] = _sites_option("Radar sites"),
             scheduler: Optional[str] = _scheduler_option("Dask scheduler"),
             workers: Optional[int] = _workers_option("Worker processes of the local cluster "
                                                      "(default: one per core)."),
             force: bool = typer.Option(False, "--force", help="Redo days already backfilled with the "
                                        "same settings and files."),
             db: str = DbOption):
    """One run per day of a date-partitioned Parquet archive, the days computed on Dask.

    Exit 0 when every day succeeded (or was already done), 1 when some day failed.
    """
    from pipeline.jobs import backfill as bf
    from pipeline.progress import terminal_progress
    from pipeline.store.query import format_rows
    with terminal_progress() as prog:
        summary = bf.backfill(db, _parse_day(date_from, "--from"), _parse_day(date_to, "--to"), plots, sites,
                              scheduler=scheduler, n_workers=workers, force=force, log=prog.log, progress=prog)
    rows = [(d.day.isoformat(), d.run_id, d.status, d.n_plots, d.message) for d in summary.days]
    typer.echo(format_rows(["day", "run_id", "status", "n_plots", "message"], rows), nl=False)
    if not summary.ok:
        _echo_err(f"Error: {len(summary.failed)} of {len(summary.days)} days failed")
        raise typer.Exit(1)


def _parse_day(text: str, what: str) -> dt.date:
    from pipeline.jobs.workflow import resolve_date
    return resolve_date(text, what)


@app.command()
@handle_errors
def export(out: Path = typer.Option(..., "--out", help="Folder for the Parquet/CSV files."),
           run_id: Optional[int] = typer.Option(None, "--run", help="Run to export (default: latest)."),
           format: str = typer.Option("parquet", "--format",
                                      help="parquet (every result table) or cat063 (ASTERIX sensor status reports)."),
           cat063_sac: Optional[int] = typer.Option(None, "--cat063-sac", help="I063/010 SAC (default: the run's setting)."),
           cat063_sic: Optional[int] = typer.Option(None, "--cat063-sic", help="I063/010 SIC (default: the run's setting)."),
           db: str = DbOption):
    """Write the latest run's result tables as Parquet (and the biases, height model and ADS-B residuals
    as CSV), named run<ID>_<table>;
    or its biases as CAT063, run<ID>_cat063.ast."""
    from pipeline import api
    for path in api.export(db, out, run_id, format=format, on_warning=lambda t: _echo_err(f"Warning: {t}"),
                           cat063_sac=cat063_sac, cat063_sic=cat063_sic):
        typer.echo(str(path))


@app.command()
@handle_errors
def sql(query: str = typer.Argument(..., help="One reading statement: SELECT, WITH ... SELECT, VALUES, TABLE, "
                                    "DESCRIBE, SHOW, SUMMARIZE, EXPLAIN (without ANALYZE)."),
        format: str = typer.Option("table", "--format", help="table, csv or json (csv and json stream "
                                   "every row)."),
        limit: int = typer.Option(1000, "--limit", help="Rows the table format prints (it says how many "
                                  "were left out)."),
        wait: float = typer.Option(10.0, "--wait", help="Seconds to retry while a writer holds the database."),
        db: str = DbOption):
    """Run a read-only ad-hoc query and print the result (answered while a run is in progress)."""
    from pipeline import api
    from pipeline.store.query import check_format
    check_format(format)
    _write_out(lambda out: api.write_sql(db, query, out, format=format, limit=limit, wait_s=wait))


@app.command()
@handle_errors
def history(radar: Optional[str] = typer.Option(None, "--radar", help="Only this radar."),
            format: str = typer.Option("table", "--format", help="table, csv or json."),
            limit: int = typer.Option(1000, "--limit", help="Rows the table format prints."),
            db: str = DbOption):
    """Each radar's biases and clock offset, run by run (with the change since the previous run)."""
    from pipeline import api
    from pipeline.store.query import check_format, write_batches
    check_format(format)
    table = api.history(db, radar)
    _write_out(lambda out: write_batches(table.to_reader(), out, fmt=format, limit=limit))


@app.command()
@handle_errors
def info(format: str = typer.Option("table", "--format", help="table or json."),
         db: str = DbOption):
    """The store's schema version, storage format (which DuckDB opens it), counts and latest run."""
    import json
    from pipeline import api
    from pipeline.store.info import format_info
    if format not in ("table", "json"):
        raise InputError(f"unknown --format {format!r}: expected table or json")
    facts = api.info(db)
    if format == "json":
        typer.echo(json.dumps(facts.as_dict(), default=str, indent=1))
    else:
        typer.echo(format_info(facts), nl=False)


@app.command()
@handle_errors
def report(out: Path = typer.Option(..., "--out", help="HTML file to write."),
           run_id: Optional[int] = typer.Option(None, "--run", help="Run to report (default: latest)."),
           db: str = DbOption):
    """Write a self-contained HTML page for a run."""
    from pipeline import report as rep
    path = rep.write_report(db, out, run_id)
    typer.echo(f"wrote {path}")


@app.command()
@handle_errors
def demo(out: Path = typer.Option(Path("demo-out"), "--out", help="Folder for the demo's files."),
         seed: int = typer.Option(1, help="Random seed.")):
    """Simulate the paper's case (12 radars, 1 hour), run everything, compare with the truth."""
    from pipeline import demo as dm
    typer.echo(dm.run_demo(out, seed=seed, log=_log))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
