"""One calibration run: fragments, alignment, iterated bias solve, clock offsets.

Entry point: :func:`run`.  Locking: a short write records the run as
``running``; the computation reads through a read-only connection (so ad-hoc
queries and other readers go on); the results and the final status are
written in one short transaction at the end.  A run that fails, is
interrupted or killed leaves earlier runs intact; a killed run's row stays
``running`` until the next run marks it ``incomplete``.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.estimate import align as align_mod, align_plots
from pipeline import results
from pipeline.estimate import solve
from pipeline.store import sqlfiles
from pipeline.estimate import adsb_heights, heights, joint as joint_mod, measurement, timing
from pipeline.estimate.anchors import Anchors
from pipeline.errors import InputError, Interrupted, RadalignError
from pipeline.estimate.model import Biases, Network
from pipeline.settings import RunSettings
from pipeline.store.sites import load_sites
from pipeline.store.db import connect, interruptible, transaction, utcnow


@dataclass
class RunResult:
    run_id: int
    status: str
    output: results.RunOutput | None
    n_plots: int
    summary: str | None = None     # the stored run's biases and clock offsets (results.bias_summary)
    alerts: list | None = None     # pipeline.jobs.alerts.Alert against the previous run (run's ``alerts``)


def _pid_alive(pid) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, ValueError):
        return False
    except PermissionError:
        return True
    return True


def _start(db_path, settings: RunSettings, workflow: str | None, input_files: list[str] | None,
           keep_running=()) -> int:
    con = connect(db_path)
    try:
        with transaction(con):
            for run_id, pid in con.execute(sqlfiles.load("run/running")).fetchall():
                if run_id in keep_running:
                    continue
                if not _pid_alive(pid) or pid == os.getpid():
                    con.execute(sqlfiles.load("run/mark_incomplete"), {"run_id": run_id})
                else:
                    # Two runs at once would compare alerts against each other's half-work.
                    raise RadalignError(f"run {run_id} (process {pid}) is still in progress on {db_path}; "
                                        f"wait for it to finish")
            run_id = con.execute("SELECT nextval('run_id_seq')").fetchall()[0][0]
            con.execute(sqlfiles.load("run/insert"), {
                "run_id": run_id, "started_at": utcnow(), "time_from": settings.time_from,
                "time_to": settings.time_to, "workflow": workflow,
                "settings_json": json.dumps(settings.to_dict()), "reference": settings.reference,
                "input_files_json": json.dumps(input_files or []), "pid": os.getpid()})
        # The row is committed (in the WAL); folding it into the file at close would
        # cost a checkpoint's writes and syncs for one row: the run's final write does it.
        con.execute("PRAGMA disable_checkpoint_on_shutdown")
        return run_id
    finally:
        con.close()


# A reader holding the file (a long interactive session) delays the final write;
# the run waits for it rather than throw away its computation.
FINISH_WAIT_S = 900.0


def _finish(db_path, run_id: int, status: str, message: str | None, output=None, stats=None,
            tables=None, warnings=None, summary: bool = False, alerts=None,
            log: Callable[[str], None] = lambda s: None) -> tuple[str | None, list | None]:
    """Record the run's final status, message, counts and warnings (and its results, if any).

    ``tables``/``warnings``: results computed elsewhere (a backfill's worker) instead of ``output``
    (whose tables are made before the file is opened for writing).  ``summary``: also return
    :func:`pipeline.results.bias_summary` of the stored run, read on this connection after the
    commit (one opening of the file fewer).  ``alerts``: thresholds
    (:class:`pipeline.jobs.alerts.Thresholds`) to compare the run with the previous one on this
    connection too, in a transaction of its own.  Returns (summary, alerts), None where not asked.
    """
    if output is not None:
        warnings = output.warnings
        # Made before the file is opened for writing: the write lock is held for the inserts only.
        tables = results.result_tables(run_id, output)
    # One thread: DuckDB's parallel scan of the Arrow tables costs twice the CPU and
    # wall of a serial one at these sizes (0.25 against 0.15 s on 6 h); the COMMIT is no slower.
    con = connect(db_path, wait_s=FINISH_WAIT_S, config={"threads": 1})
    try:
        with transaction(con):
            if tables is not None:
                results.insert_result_tables(con, tables)
            stats = stats or {}
            con.execute(sqlfiles.load("run/finish"), {
                "finished_at": utcnow(), "status": status, "message": message, "run_id": run_id,
                "warnings": json.dumps(warnings) if warnings else None,
                **{k: stats.get(k) for k in ("n_plots", "n_fragments", "n_fragments_used",
                                             "n_iterations", "converged")}})
        text = results.bias_summary(db_path, run_id, con) if summary else None
        found = None
        if alerts is not None:
            from pipeline.jobs import alerts as alerts_mod
            found = alerts_mod.check_run(db_path, run_id, alerts, log=log, con=con)
        return text, found
    finally:
        con.close()


def start_run(db_path, settings: RunSettings, *, workflow: str | None = None,
              input_files: list[str] | None = None, keep_running=()) -> int:
    """Record a new run as ``running`` (the first transaction of :func:`run`); its run_id.

    ``keep_running``: run ids this process has in progress itself (a backfill's
    other days), left running instead of being marked incomplete.
    """
    return _start(db_path, settings, workflow, input_files, keep_running)


def finish_run(db_path, run_id: int, status: str, message: str | None = None, *,
               tables: dict | None = None, stats: dict | None = None,
               warnings: list[str] | None = None) -> None:
    """Record a run's result tables (:func:`pipeline.results.result_tables`, with
    this run_id), warnings and final status in one transaction, as :func:`run` does."""
    _finish(db_path, run_id, status, message, stats=stats, tables=tables, warnings=warnings)


ProgressFactory = Callable[[str, int], Callable[[int], None]]


def _mask(radars: dict[int, str], n: int) -> np.ndarray:
    out = np.zeros(n, dtype=bool)
    out[list(radars)] = True
    return out


def measured_network(con, settings: RunSettings) -> Network:
    """The stored radar network with the run's measurement model (refraction, heights).

    Also registers, on ``con``, the SQL height of pressure-only plots from the
    same height model, so that every caller of :func:`calibrate` (a run, a
    backfilled day) places plots the same way.
    """
    height_model = measurement.height_model_of(settings)
    heights.register_sql(con, height_model)
    adsb_heights.register(con, settings)
    sites = load_sites(con)
    if len(sites) < 2:
        raise InputError("fewer than two radar sites are stored")
    return Network(sites, refraction=measurement.refraction_of(settings), height_model=height_model)


class StorePlots:
    """Where :func:`calibrate` reads the plots of its slice: the store open on ``con``.

    Each method is one stage's access to the plots; a pooled multi-day run
    (:mod:`pipeline.jobs.pool`) gives another object with the same methods,
    whose days live on Dask workers.
    """

    def __init__(self, con):
        self.con = con

    def count_window(self, settings: RunSettings) -> int:
        return self.con.execute(sqlfiles.load("run/count_window"), align_mod.window(settings)).fetchall()[0][0]

    def setup(self, network: Network, settings: RunSettings, anchors) -> joint_mod.JointSetup:
        """Form the fragments (frag_groups) and the run's joint terms."""
        align_mod.form_groups(self.con, settings)
        return joint_mod.setup(self.con, network, settings, anchors)

    def total_plots(self) -> int:
        return int(self.con.sql("SELECT coalesce(sum(n_plots), 0) FROM frag_groups").fetchall()[0][0])

    def align(self, network: Network, biases: Biases, settings: RunSettings, **kw) -> align_mod.Alignment:
        return align_mod.align(self.con, network, biases, settings, **kw)

    def height_model_changed(self, network: Network) -> None:
        heights.register_sql(self.con, network.height_model, network)
        # The plots the alignment keeps in memory carry heights from the old model.
        align_plots.forget(self.con)

    def clock_offsets(self, network: Network, biases: Biases, al, settings: RunSettings, estimable,
                      **kw) -> timing.TimeResult:
        return timing.clock_offsets(self.con, network, biases, al, settings, estimable, **kw)


def calibrate(con, network: Network, settings: RunSettings,
              log: Callable[[str], None] = lambda s: None,
              progress: ProgressFactory | None = None,
              anchors: Anchors | Callable[..., Anchors | None] | None = None,
              plots: StorePlots | None = None, run_id: int | None = None) -> results.RunOutput:
    """The computation of a run on an open (read-only) connection; writes nothing.

    ``progress(label, total_plots)`` returns a callback advanced by the plots
    of each processed batch (a progress bar, or nothing).  ``anchors``:
    external observations of biases and height-model parameters
    (:mod:`pipeline.estimate.anchors`), or a callable ``anchors(con, network,
    settings)`` that makes them (e.g. from ADS-B).  The run's global
    parameters (refractivity, height model) are totals on ``network``: updated
    after each solve, and the SQL height of pressure-only plots re-registered
    so that the next alignment places plots with them.  ``plots``: where
    the plots are read (default: the store on ``con``; a pooled run passes
    its days, with ``con`` None and no ADS-B reference).  ``run_id``: the run
    the output is stored under, if known: the result tables that do not depend
    on the clock offsets are then built on a thread while the clock stage
    computes (``RunOutput.prepared``, used by :func:`pipeline.results.result_tables`).
    """
    plots = plots if plots is not None else StorePlots(con)
    R = len(network)
    biases = Biases.zeros(R)
    if callable(anchors):
        anchors = anchors(con, network, settings)
    matches = None
    if settings.reference == "adsb":
        # Only here: the ADS-B reference (and scipy.sparse with it) costs a plain run's start-up nothing.
        from pipeline.estimate import reference
        adsb, matches = reference.adsb_anchors(con, network, settings)
        if settings.adsb_height_model:
            network, height_anchor = adsb_heights.calibrated_network(con, network, settings)
            adsb.height += [height_anchor] if height_anchor is not None else []
        anchors = adsb.merged(anchors)
        log(f"ADS-B reference: {len(matches)} plots matched; anchors for "
            + (", ".join(network.radar_ids[a.radar] for a in anchors.clock) or "no radar"))
    n_window = plots.count_window(settings)
    if n_window == 0:
        raise RadalignError(f"no plots between {settings.time_from or 'the first plot'} and "
                            f"{settings.time_to or 'the last plot'}: nothing to calibrate")
    joint = plots.setup(network, settings, anchors)
    total = plots.total_plots()
    bar = (lambda label: progress(label, total)) if progress else (lambda label: None)
    excluded: dict[int, str] = {}
    judged = False
    iterations = []
    converged = False
    inc = None
    al = None
    raw_y = None
    for it in range(1, settings.max_iterations + 1):
        al = plots.align(network, biases, settings, progress=bar(f"iteration {it}: alignment"),
                         excluded_radars=_mask(excluded, R))
        if al.n_groups == 0:
            raise RadalignError("no fragment has plots of two radars: nothing to align "
                                "(check the time window and that aircraft ids match across radars)")
        if it == 1:
            # The offsets observed on the uncorrected plots, kept for alignment_pair.d_m.
            raw_y = al.g_y.copy()
        inc = solve.solve_increment(network, biases, al, settings, excluded,
                                    paper_weights=inc.paper_weights if inc is not None else None,
                                    judge_geometry=not judged, final=it == settings.max_iterations,
                                    joint=joint)
        if it == 1:
            for name, why in inc.fixed_globals.items():
                log(f"{name} stays at its setting: {why}")
        global_steps = _apply_globals(plots, network, inc)
        newly = [r for r in range(R) if not inc.estimable[r] and r not in excluded]
        judged = judged or inc.geometry_judged
        # A verdict stays: lack of overlap does not change with the biases,
        # and the geometry is judged once, at convergence.
        excluded = {r: inc.reason[r] for r in range(R) if not inc.estimable[r]}
        keep = ~_mask(excluded, R)
        # A radar found not estimable is no longer corrected: its estimate is not trusted.
        biases = Biases(np.where(keep, biases.azimuth_deg + inc.delta.azimuth_deg, 0.0),
                        np.where(keep, biases.range_m + inc.delta.range_m, 0.0),
                        np.where(keep, biases.range_gain + inc.delta.range_gain, 0.0))
        step_az = float(np.max(np.abs(inc.delta.azimuth_deg), initial=0.0))
        step_r = float(np.max(np.abs(inc.delta.range_m), initial=0.0))
        iterations.append({"iteration": it, "cost": inc.cost, "residual_rms_m": inc.residual_rms_m,
                           "max_azimuth_step_deg": step_az, "max_range_step_m": step_r,
                           "fragments_used": inc.n_fragments_used, "fragment_radars_used": inc.n_groups_used,
                           "groups_not_finite": inc.groups_not_finite, "damped_steps": inc.damped_steps})
        log(f"iteration {it}: max step {step_az:.2e} deg, {step_r:.3g} m; "
            f"{inc.n_fragments_used} fragments, residual RMS {inc.residual_rms_m:.1f} m"
            + (f"; {inc.groups_not_finite} groups left out (model not finite)" if inc.groups_not_finite else ""))
        if not inc.estimable.any():
            break
        if step_az < settings.tol_azimuth_deg and step_r < settings.tol_range_m and not newly \
                and global_steps:
            converged = True
            break
    if not converged:
        # The last increment was not negligible: align once more with the final
        # biases for the tables and the clock offsets.  When converged, the last
        # alignment differs from that by less than the tolerances, and one pass
        # over the plots is saved.
        al = plots.align(network, biases, settings, noise_model=al.noise_model,
                         progress=bar("final alignment"), excluded_radars=_mask(excluded, R))
    _require_two_estimable(network, inc)
    # A time reference that cannot be used tonight falls back to the mean-zero
    # gauge inside the clock stage, which says so in tres.warnings.
    prepared = None if run_id is None else results.PreparedTables(
        run_id, results.RunOutput(network, biases, inc, al, None, iterations, converged, raw_y))
    tres = plots.clock_offsets(network, biases, al, settings, inc.estimable, anchors=anchors,
                               fragment_range_offset_m=inc.fragment_range_offset_m,
                               bias_cov=inc.cov[:R * inc.k, :R * inc.k])
    warnings = list(tres.warnings)
    if settings.reference == "adsb" and tres.time_reference != "adsb":
        warnings.append("--reference adsb: no radar has enough plots matched to ADS-B, so clock offsets "
                        "are relative to the network's gauge and biases are tied to the sites only")
    for text in warnings:
        log(f"warning: {text}")
    log("clock offsets: " + ", ".join(f"{network.radar_ids[r]} {tres.offset_s[r]:+.3f} s"
                                      for r in range(R) if tres.estimable[r]))
    residuals = None
    if matches:
        from pipeline.estimate import reference
        residuals = reference.adsb_residuals(matches, network, biases, tres.offset_s)
    return results.RunOutput(network, biases, inc, al, tres, iterations, converged, raw_y, warnings,
                             adsb_residuals=residuals, prepared=prepared)


def _apply_globals(plots: StorePlots, network: Network, inc) -> bool:
    """Add the increment of the global parameters to the network (and the SQL height macro).

    True when their steps are below their tolerances (a tenth of the Jacobian steps).
    """
    names = inc.global_names
    if not names:
        return True
    joint_mod.apply(network, names, inc.global_delta)
    if any(n in joint_mod.HEIGHT_GLOBALS for n in names):
        plots.height_model_changed(network)
    return joint_mod.steps_negligible(inc)


def _require_two_estimable(network: Network, inc) -> None:
    """Fewer than two estimable radars calibrate nothing: the run fails, saying why."""
    n = int(inc.estimable.sum())
    if n >= 2:
        return
    why: dict[str, list[str]] = {}
    for r in np.flatnonzero(~inc.estimable):
        why.setdefault(str(inc.reason[r] or "no reason recorded"), []).append(network.radar_ids[r])
    detail = "; ".join(f"{', '.join(ids)}: {text}" for text, ids in why.items())
    raise RadalignError(f"only {n} of {len(network)} radars are estimable, at least two are needed "
                        f"(check the time window, the radars' overlap and the fragment settings): {detail}")


def run(db_path: str | Path, settings: RunSettings, *, workflow: str | None = None,
        input_files: list[str] | None = None, log: Callable[[str], None] = lambda s: None,
        progress: ProgressFactory | None = None, source=None, alerts=None) -> RunResult:
    """Run the whole pipeline on the store and record the results under a new run_id.

    ``alerts``: :class:`pipeline.jobs.alerts.Thresholds` to compare a successful run with
    the previous one (stored in ``alerts``, returned in ``RunResult.alerts``), on the run's
    last connection to the file.

    ``source``: plots from elsewhere than the store (a pooled run's days on
    Dask, :mod:`pipeline.jobs.pool`): a context-manager factory
    ``source(log)`` yielding ``(network, plots)`` for :func:`calibrate`.
    """
    settings.validate()
    if not Path(db_path).exists():
        raise InputError(f"database {db_path} does not exist (run `radalign ingest` first)")
    run_id = _start(db_path, settings, workflow, input_files)
    log(f"run {run_id} started")
    try:
        if source is not None:
            with source(log) as (network, plots):
                output = calibrate(None, network, settings, log, progress, plots=plots, run_id=run_id)
        else:
            con = connect(db_path, read_only=True, memory_limit=settings.memory_limit,
                          temp_directory=settings.temp_directory)
            try:
                with interruptible(con):
                    output = calibrate(con, measured_network(con, settings), settings, log, progress,
                                       run_id=run_id)
            finally:
                con.close()
    except KeyboardInterrupt:
        _finish(db_path, run_id, "interrupted", "interrupted by the user (Ctrl-C)")
        raise Interrupted(f"run {run_id} interrupted; stored data is intact") from None
    except RadalignError as exc:
        _finish(db_path, run_id, "failed", str(exc))
        raise
    except Exception as exc:
        _finish(db_path, run_id, "failed", f"{type(exc).__name__}: {exc}")
        raise RadalignError(f"run {run_id} failed: {type(exc).__name__}: {exc}") from exc
    al = output.alignment
    stats = {"n_plots": al.n_plots, "n_fragments": al.n_fragments,
             "n_fragments_used": int(al.f_used.sum()), "n_iterations": len(output.iterations),
             "converged": output.converged}
    summary, found = _finish(db_path, run_id, "success",
                             None if output.converged else "did not converge within max_iterations", output,
                             stats, summary=True, alerts=alerts, log=log)
    log(f"run {run_id} finished")
    return RunResult(run_id, "success", output, al.n_plots, summary, found)
