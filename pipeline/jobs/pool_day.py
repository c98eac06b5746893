"""One day of a pooled multi-day run, held on a Dask worker for the whole run.

Entry point: :class:`PoolDay`, created as a Dask actor (``client.submit(PoolDay,
..., actor=True)``) so that its DuckDB, its fragments and its plots kept in
memory live on one worker from the first iteration to the last.  Like a
backfilled day (:mod:`pipeline.jobs.backfill_day`) it ingests the day's
Parquet files into a DuckDB file of its own in a temporary folder on the
worker and never touches the client's store; unlike it, it calibrates
nothing: each call returns the day's share of one stage of the pooled run,
reduced over its plots (per-group sums, per-group moments), and the client
(:mod:`pipeline.jobs.pool`) assembles the days and solves.
"""
from __future__ import annotations

import glob
import shutil
import tempfile
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, RadalignError


class PoolDay:
    """The plots of one day (``settings``' window) and what the pooled run's stages need of them.

    ``sites``: the client store's :class:`pipeline.store.sites.Site` rows;
    ``settings``: the run's settings with the day as window.
    """

    def __init__(self, day: str, files: list[str], sites: list, settings):
        self.day, self.files, self.sites, self.settings = day, list(files), list(sites), settings
        self.folder: str | None = None
        self.con = None
        self.height_model = None
        self.g_radar = np.zeros(0, np.int32)
        self.n_plots = 0

    def open(self, network) -> dict:
        """Ingest the day and form its fragments; the day's static tables, or ``{"error": why}``.

        ``network``: the client's (radar order, starting measurement model).
        Returned: ``n_window`` (plots in the window), per group in gid order
        ``fid``, ``radar_idx``, ``n_plots``; per fragment ``frags``
        (aircraft_id, t_min, t_max); ``pressure`` (per group, for the joint
        height terms) or None.
        """
        try:
            return self._open(network)
        except RadalignError as exc:
            self.close()
            return {"error": str(exc)}
        except Exception as exc:        # reported by the client as the day's failure
            self.close()
            return {"error": f"{type(exc).__name__}: {exc}"}

    def _open(self, network) -> dict:
        from pipeline.estimate import align as align_mod, joint
        from pipeline.jobs.backfill_day import tune_malloc
        from pipeline.calibration import StorePlots, measured_network
        from pipeline.store import ingest
        from pipeline.store.db import connect
        from pipeline.store.sites import store_sites

        if not self.files:
            raise InputError("no plot files for this day")
        tune_malloc()                        # a Dask worker's malloc setting costs ~1.8x CPU (see there)
        self.folder = tempfile.mkdtemp(prefix="radalign-pool-")
        db = Path(self.folder) / "day.duckdb"
        con = connect(db)
        try:
            store_sites(con, self.sites, Path("sites of the client's store"))
        finally:
            con.close()
        # The paths are files, not patterns: escape any glob characters in them.
        ingest.ingest(db, [glob.escape(f) for f in self.files])
        s = self.settings
        self.con = connect(db, read_only=True, memory_limit=s.memory_limit, temp_directory=s.temp_directory)
        measured_network(self.con, s)        # registers the SQL heights (and ADS-B placements) as a run does
        self._use_height_model(network)
        store = StorePlots(self.con)
        n_window = int(store.count_window(s))
        if n_window == 0:
            raise InputError("no plots in the day's window")
        store.setup(network, s, None)        # frag_groups
        cols, self.g_radar = align_mod.group_table(self.con, network)
        self.n_plots = int(cols["n_plots"].sum())
        frags = align_mod.fragment_table(self.con)
        pressure = joint.group_pressure(self.con) if network.height_model is not None else None
        return {"n_window": n_window, "fid": np.asarray(cols["fid"], np.int64), "radar_idx": self.g_radar,
                "n_plots": np.asarray(cols["n_plots"], np.int64),
                "frags": {k: np.asarray(frags[k]) for k in ("aircraft_id", "t_min", "t_max")},
                "pressure": None if pressure is None else {k: np.asarray(v) for k, v in pressure.items()}}

    def _use_height_model(self, network) -> None:
        """Place pressure-only plots with the network's height model (the solve moves it)."""
        from pipeline.estimate import align_plots, heights
        if network.height_model != self.height_model:
            heights.register_sql(self.con, network.height_model, network)
            # The plots kept in memory carry heights from the old model.
            align_plots.forget(self.con)
            self.height_model = network.height_model

    def sums(self, network, biases) -> np.ndarray:
        """(10, G_day) the day's per-group sums of its plots corrected by ``biases``
        (:func:`pipeline.estimate.align_plots.group_sums`), placed with ``network``'s model."""
        from pipeline.estimate import align as align_mod, align_plots
        self._use_height_model(network)
        s = self.settings
        return align_plots.group_sums(self.con, align_mod.window_params(s), s, network, biases, self.g_radar,
                                      self.n_plots)

    def moments(self, network, biases, al, bias_estimable) -> dict:
        """The day's per-(fragment, radar) moments of the clock stage (:func:`pipeline.estimate.timing.
        track_moments`); ``al``: the day's slice of the pooled alignment (its own fid numbers)."""
        from pipeline.estimate import timing
        self._use_height_model(network)
        mom = timing.track_moments(self.con, network, biases, al, self.settings, bias_estimable)
        return {k: np.asarray(v) for k, v in mom.items()}

    def close(self) -> None:
        """Close the day's DuckDB and delete its folder."""
        if self.con is not None:
            self.con.close()
            self.con = None
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None

    def __del__(self):
        self.close()
