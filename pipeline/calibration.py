"""The computation of a run: fragments, alignment, iterated bias solve, clock offsets.

Entry point: :func:`calibrate` (on an open connection, writes nothing);
:func:`measured_network` makes the network it calibrates.  :mod:`pipeline.run`
records a run around it; imported on a thread while the run's first DuckDB
work (recording the run, opening the store) goes on.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from pipeline.estimate import align as align_mod, align_plots
from pipeline import results
from pipeline.estimate import solve
from pipeline.store import sqlfiles
from pipeline.estimate import adsb_heights, heights, joint as joint_mod, measurement, timing
from pipeline.estimate.anchors import Anchors
from pipeline.errors import InputError, RadalignError
from pipeline.estimate.model import Biases, Network
from pipeline.settings import RunSettings
from pipeline.store.sites import load_sites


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
              plots: StorePlots | None = None) -> results.RunOutput:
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
    its days, with ``con`` None and no ADS-B reference).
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
                                    joint=joint, previous=inc)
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
                             adsb_residuals=residuals)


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
