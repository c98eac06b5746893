"""Pooled multi-day run: one set of biases and clock offsets over many days, the days on Dask.

Entry point: :func:`pooled_run`.  Each day of [date_from, date_to) of a
date-partitioned archive (``.../date=YYYY-MM-DD/*.parquet``) is held by a
Dask actor (:class:`pipeline.jobs.pool_day.PoolDay`) on a worker, with its
plots in a DuckDB of its own.  The run itself is :func:`pipeline.calibration.calibrate`
on the client, with :class:`DaysOnDask` as its plots: every alignment is a
map over the days (each corrects its plots by the current biases and reduces
them to per-(fragment, radar) sums, G x 10 numbers however many plots) and a
reduce on the client (the days' sums side by side, then the same alignment
geometry, noise model, robust solve and observability judgement as one
process).  The clock stage is one more map (per-(fragment, radar) moments).

Why the reduce is of per-group sums and not of summed normal equations: the
solve's additive pieces (normal matrix, gradient, clustered meat, chi2) are
sums over fragments, but its robust scale is a median of residuals, the
noise model a fit over all groups, the observability selection a backward
elimination on the whole normal matrix, and the per-aircraft offsets tie
fragments of the same aircraft on different days.  With the groups' sums
gathered, every one of those steps sees exactly the fragments a one-process
run sees, so the pooled run equals ``radalign run --from D1 --to D2`` on the
same plots in one store (to rounding), while the work that grows with plots
stays on the workers.  An aircraft id seen on two days is one aircraft (one
transponder range offset, one cluster of the standard errors), as in the
one-process run.

Fragments are cut on a fixed UTC grid of ``fragment_s``; a day holds whole
fragments only when ``fragment_s`` divides a day (the default 150 s does).
The client writes one run (``runs.workflow`` ``'pooled'``, its window
D1..D2, the input files) in the two transactions of ``radalign run``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import os
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline import run as run_mod
from pipeline.errors import InputError, RadalignError
from pipeline.estimate import align as align_mod, joint as joint_mod, measurement, timing
from pipeline.estimate.model import Network
from pipeline.jobs import backfill as bf
from pipeline.jobs.backfill_archive import files_by_day
from pipeline.settings import RunSettings

WORKFLOW = "pooled"           # runs.workflow of a pooled run
SECONDS_PER_DAY = 86_400


def pooled_run(db_path: str | Path, date_from: dt.date, date_to: dt.date, plots: str,
               sites_path: str | Path | None = None, settings: RunSettings | None = None, *,
               scheduler: str | None = None, n_workers: int | None = None, processes: bool = True,
               log: Callable[[str], None] = lambda s: None, progress=None) -> int:
    """One run over the days [date_from, date_to) of the archive matching ``plots``; its run_id.

    ``sites_path``: radar sites stored first (as ingest does); ``scheduler``:
    a running Dask scheduler (tcp://HOST:PORT), otherwise a LocalCluster of
    ``n_workers`` processes (threads if not ``processes``).  A day without
    files is an InputError before anything is recorded; a day that fails on
    its worker (no plots in the day, unreadable files) fails the run, its
    message naming the day, and no results are written.  Ctrl-C cancels the
    cluster's work and records the run as interrupted.
    """
    bf.check_cluster_options(db_path, sites_path, scheduler, n_workers)
    days = bf.day_range(date_from, date_to)
    base = pool_settings(settings or RunSettings(), date_from, date_to)
    files = files_by_day(plots)
    missing = [d.isoformat() for d in days if d not in files]
    if missing:
        raise InputError(f"--plots {plots}: no files for day{'s' * (len(missing) > 1)} {', '.join(missing)} "
                         f"(a pooled run needs every day of --from .. --to)")
    sites = bf.client_sites(db_path, sites_path)
    day_files = {d: [str(p) for p in files[d]] for d in days}
    inputs = [f for d in days for f in day_files[d]]
    # No more local workers than days: each costs a process start.
    n_local = min(n_workers or os.cpu_count() or 1, len(days))

    @contextlib.contextmanager
    def source(log_):
        with bf.dask_client(scheduler, n_local, processes, log_, purpose="pooled run") as client:
            network = Network(sites, refraction=measurement.refraction_of(base),
                              height_model=measurement.height_model_of(base))
            pool = DaysOnDask(client, {d: bf.day_settings(base, d) for d in days}, day_files, sites)
            try:
                pool.open(network)
                yield network, pool
            except KeyboardInterrupt:
                pool.close(wait=False)       # Ctrl-C: drop the days' work now
                raise
            finally:
                pool.close()

    result = run_mod.run(db_path, base, workflow=WORKFLOW, input_files=inputs, log=log, progress=progress,
                         source=source)
    return result.run_id


def days_of(time_from: dt.datetime | None, time_to: dt.datetime | None) -> tuple[dt.date, dt.date]:
    """``--from``/``--to`` of a pooled run as days: both given, both midnights (UTC)."""
    if time_from is None or time_to is None:
        raise InputError("--pool-days needs --from DAY and --to DAY (--to exclusive)")
    for what, t in (("--from", time_from), ("--to", time_to)):
        if t.time() != dt.time(0):
            raise InputError(f"{what} {t.isoformat()}: --pool-days pools whole days, give a date "
                             f"(a midnight, UTC)")
    return time_from.date(), time_to.date()


def pool_settings(settings: RunSettings, date_from: dt.date, date_to: dt.date) -> RunSettings:
    """The run's settings with its window D1..D2 (midnights); what a pooled run cannot do is refused."""
    if settings.reference != "network":
        raise InputError(f"--pool-days: --reference {settings.reference} is not supported (the ADS-B "
                         f"reference reads the store's reports); use --reference network")
    if SECONDS_PER_DAY % settings.fragment_s:
        raise InputError(f"--pool-days needs a fragment_s that divides a day (86400 s) so that no fragment "
                         f"spans midnight; got {settings.fragment_s}")
    start = dt.datetime(date_from.year, date_from.month, date_from.day)
    end = dt.datetime(date_to.year, date_to.month, date_to.day)
    return dataclasses.replace(settings, time_from=start, time_to=end).validate()


class DaysOnDask:
    """The plots of :func:`pipeline.calibration.calibrate` (the methods of :class:`pipeline.calibration.StorePlots`),
    held by one :class:`~pipeline.jobs.pool_day.PoolDay` actor per day.

    The days' groups and fragments are numbered one after the other in day
    order, the order a one-process run numbers them (window-major on the UTC
    grid, windows of a day before the next day's).
    """

    def __init__(self, client, settings_by_day: dict, files_by_day_: dict, sites: list):
        self.client, self.settings_by_day, self.files, self.sites = client, settings_by_day, files_by_day_, sites
        self.days = sorted(settings_by_day)
        self.futures: list = []
        self.actors: list = []
        self.tables: list[dict] = []

    def open(self, network: Network) -> None:
        """Start each day's actor (round robin over the workers) and read its fragments."""
        from pipeline.jobs.pool_day import PoolDay
        workers = sorted(self.client.scheduler_info(n_workers=-1)["workers"])
        if not workers:
            raise RadalignError("the Dask cluster has no workers")
        for i, day in enumerate(self.days):
            fut = self.client.submit(PoolDay, day.isoformat(), self.files[day], self.sites,
                                     self.settings_by_day[day], actor=True, workers=[workers[i % len(workers)]],
                                     key=f"radalign-pool-{day.isoformat()}-{id(self)}")
            self.futures.append(fut)
        # The actors' proxies talk through the client current when they are made (ours is not
        # the default client: a process may hold others).
        with self.client.as_current():
            self.actors = [self._result(day, fut) for day, fut in zip(self.days, self.futures)]
        self.tables = self._map("open", network)
        for day, t in zip(self.days, self.tables):
            if "error" in t:
                raise RadalignError(f"pooled run: day {day}: {t['error']}")
        f_counts = [len(t["frags"]["aircraft_id"]) for t in self.tables]
        self.f_offset = np.r_[0, np.cumsum(f_counts)].astype(np.int64)
        self.g_offset = np.r_[0, np.cumsum([len(t["fid"]) for t in self.tables])].astype(np.int64)
        self.g_fid = np.concatenate([t["fid"] + f0 for t, f0 in zip(self.tables, self.f_offset)])
        self.g_radar = np.concatenate([t["radar_idx"] for t in self.tables]).astype(np.int32)
        self.frags = {k: np.concatenate([t["frags"][k] for t in self.tables])
                      for k in ("aircraft_id", "t_min", "t_max")}

    def _result(self, day, fut):
        try:
            return fut.result()
        except Exception as exc:     # the worker died or the task could not run
            raise RadalignError(f"pooled run: day {day}: the Dask task failed: "
                                f"{type(exc).__name__}: {exc}") from exc

    def _map(self, method: str, *args, per_day=None, progress=None) -> list:
        """``actor.method(*args, *per_day[i])`` on every day at once; the results in day order."""
        calls = [getattr(a, method)(*args, *(per_day[i] if per_day else ())) for i, a in enumerate(self.actors)]
        out = []
        for i, (day, call) in enumerate(zip(self.days, calls)):
            out.append(self._result(day, call))
            if progress is not None:
                progress(int(self.tables[i]["n_plots"].sum()) if self.tables else 0)
        return out

    # The methods calibrate() calls (pipeline.calibration.StorePlots).

    def count_window(self, settings: RunSettings) -> int:
        return sum(t["n_window"] for t in self.tables)

    def setup(self, network: Network, settings: RunSettings, anchors) -> joint_mod.JointSetup:
        pressure = None
        if all(t["pressure"] is not None for t in self.tables):
            pressure = {k: np.concatenate([t["pressure"][k] for t in self.tables])
                        for k in self.tables[0]["pressure"]}
        return joint_mod.setup(None, network, settings, anchors, pressure=pressure)

    def total_plots(self) -> int:
        return int(sum(t["n_plots"].sum() for t in self.tables))

    def align(self, network: Network, biases, settings: RunSettings, noise_model=None, progress=None,
              excluded_radars=None) -> align_mod.Alignment:
        sums = np.concatenate(self._map("sums", network, biases, progress=progress), axis=1)
        return align_mod.assemble(network, settings, self.g_fid, self.g_radar, sums, self.frags,
                                  noise_model, excluded_radars)

    def height_model_changed(self, network: Network) -> None:
        """Nothing here: every call sends the network, and each day re-places its plots when it changed."""

    def clock_offsets(self, network: Network, biases, al, settings: RunSettings, estimable,
                      **kw) -> timing.TimeResult:
        slices = [(self.day_slice(al, i), estimable) for i in range(len(self.days))]
        parts = self._map("moments", network, biases, per_day=slices)
        for part, f0 in zip(parts, self.f_offset):
            part["fid"] = part["fid"] + f0
        mom = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        return timing.clock_offsets(None, network, biases, al, settings, estimable, moments=mom, **kw)

    def day_slice(self, al: align_mod.Alignment, i: int) -> align_mod.Alignment:
        """Day ``i``'s groups and fragments of the pooled alignment, its fragments numbered from 0."""
        g = slice(int(self.g_offset[i]), int(self.g_offset[i + 1]))
        f = slice(int(self.f_offset[i]), int(self.f_offset[i + 1]))
        kw = {name: (v[g] if name.startswith("g_") else v[f] if name.startswith("f_") else v)
              for name, v in al.__dict__.items()}
        kw["g_fid"] = kw["g_fid"] - self.f_offset[i]
        return align_mod.Alignment(**kw)

    def close(self, wait: bool = True) -> None:
        """Release the days; ``wait``: for each to delete its folder first (best effort: on Ctrl-C
        or a failure the cluster may be going away, and a day deletes its folder when released)."""
        with contextlib.suppress(Exception):
            calls = [a.close() for a in self.actors]
            for c in calls if wait else ():
                c.result(timeout=30)
        with contextlib.suppress(Exception):
            self.client.cancel(self.futures)
        self.actors, self.futures = [], []
