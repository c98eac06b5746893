"""Bias solver (method stage 3): one increment of every radar's biases.

Entry point: :func:`solve_increment`.  The exact model and the estimator
interface are in :mod:`pipeline.estimate.solve_base`; the two estimators,
variants of that interface, are :class:`~pipeline.estimate.solve_robust.RobustGLS`
("robust", the default: weighted GLS with Huber reweighting, Gauss-Newton) and
:class:`~pipeline.estimate.solve_paper.PaperD2` ("paper": Bedin, Ivanov &
Fedotov's D^2-weighted functional by coordinate descent).

Radars with too few fragments, whose biases the normal matrix cannot
separate, or whose standard errors exceed the limits (too little variety of
geometry) come out not estimable and are left out
(:mod:`pipeline.estimate.observability`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.estimate import observability as obs
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.reference import fuse_bias_anchors
from pipeline.estimate.solve_base import Estimator, Problem
from pipeline.estimate.solve_paper import PaperD2
from pipeline.estimate.solve_robust import RobustGLS


@dataclass
class Increment:
    delta: Biases                 # increment to add to the current biases
    cov: np.ndarray               # (R*k, R*k) covariance of the parameters (NaN where not estimable)
    estimable: np.ndarray         # (R,) bool
    reason: np.ndarray            # (R,) object, why not estimable
    n_fragments: np.ndarray       # (R,) fragments the radar's estimate uses
    cost: float
    residual_rms_m: float         # RMS of the centred cross-track residuals
    variance_factor: float        # robust: weighted residual variance per degree of freedom, the factor
                                  # that scales the inverse normal matrix into `cov`; NaN for "paper"
    chi2_per_dof: float           # both: sum of (centred residual / modelled sigma)^2 per degree of freedom
    n_groups_used: int
    n_fragments_used: int
    k: int                        # parameters per radar (2, or 3 with range gain)
    g_residual: np.ndarray        # (G,) centred residual after the increment, NaN where unused
    paper_weights: tuple | None = None   # paper estimator: (sorted pair keys, D^2 weights) it froze
    geometry_judged: bool = False        # the standard errors were held against the limits
    groups_not_finite: int = 0           # groups left out of some step of the accepted fit: their model
                                         # was not finite there (see solve_robust)
    damped_steps: int = 0                # trial steps the accepted fit rejected and damped

    def sigma(self, radar: int, param: int) -> float:
        i = radar * self.k + param
        return float(np.sqrt(self.cov[i, i])) if np.isfinite(self.cov[i, i]) else float("nan")


ESTIMATORS = {"robust": RobustGLS, "paper": PaperD2}


def make_estimator(settings, paper_weights=None) -> Estimator:
    """The estimator named by ``settings.estimator``; the paper's with its frozen weights."""
    if settings.estimator == "paper":
        return PaperD2(paper_weights)
    return ESTIMATORS[settings.estimator]()


def solve_increment(network: Network, biases: Biases, al, settings,
                    excluded: dict[int, str] | None = None, paper_weights=None, *,
                    judge_geometry: bool = True, final: bool = False, anchors=None) -> Increment:
    """Solve for the increment of all estimable radars' biases from one alignment.

    ``excluded`` maps radar index -> reason for radars already judged not
    estimable (their fragments are left out).  With ``judge_geometry`` the
    standard errors are held against the limits once the solve has
    converged (its increment below the tolerances) or on the ``final``
    iteration: the first iterations' errors, before the big biases are
    corrected, are no verdict.  The verdict is made once, on the solve with
    every candidate radar (``Increment.geometry_judged`` says it was made).
    ``paper_weights``: the paper estimator's first-iteration weights
    (``Increment.paper_weights``).  ``anchors``: external observations of
    total biases (:mod:`pipeline.estimate.anchors`), combined with the
    network's estimate of the accepted fit (a Gaussian update,
    :func:`pipeline.estimate.reference.fuse_bias_anchors`).

    The judging is a loop of named steps (:mod:`pipeline.estimate.observability`):
    each pass either accepts its solve or rules out at least one radar and
    solves again without it.
    """
    R = len(network)
    k = 3 if settings.estimate_range_gain else 2
    reason = np.full(R, None, dtype=object)
    for r, why in (excluded or {}).items():
        reason[r] = why
    geometry_judged = False
    estimator = make_estimator(settings, paper_weights)
    for _pass in range(R + 1):           # each pass that does not return rules out a radar
        active = np.array([why is None for why in reason])
        groups = obs.usable_groups(al, active)
        if not active.any():
            break
        ruled_out = obs.judge_overlap(groups, active, settings)
        if not ruled_out:
            mask = np.repeat(active, k)
            problem = Problem(network, biases, al, groups.sel, k, settings, mask)
            fit = estimator.fit(problem)
            sig = np.sqrt(np.abs(np.diag(fit.cov))).reshape(R, k)
            ruled_out = obs.judge_separable(sig, fit.normal, mask, active, k)
        if not ruled_out and judge_geometry and not geometry_judged and (
                final or _negligible(fit.delta.reshape(R, k), active, settings)):
            # Judged once, on the solve with every candidate radar: leaving a
            # radar out weakens its neighbours, and re-judging them after each
            # removal would peel a network apart.
            geometry_judged = True
            ruled_out = obs.judge_geometry(sig, active, settings)
        if not ruled_out:
            inc = _increment(problem, groups, active, reason, fit, getattr(estimator, "frozen", None),
                             geometry_judged)
            return fuse_bias_anchors(inc, biases, anchors)
        for r, why in ruled_out.items():
            reason[r] = why
    R_k = R * k
    return Increment(Biases.zeros(R), np.full((R_k, R_k), np.nan), np.zeros(R, bool), reason,
                     np.zeros(R, np.int64), float("nan"), float("nan"), float("nan"), float("nan"), 0, 0, k,
                     np.full(al.n_groups, np.nan))


def _negligible(d: np.ndarray, active: np.ndarray, settings) -> bool:
    """The active radars' increments (R, k) are below both tolerances: the solve has converged."""
    return bool(np.max(np.abs(d[active, 0]), initial=0.0) < settings.tol_azimuth_deg
                and np.max(np.abs(d[active, 1]), initial=0.0) < settings.tol_range_m)


def _increment(problem, groups, active, reason, fit, paper_weights, geometry_judged):
    """The accepted fit as an Increment (zero increment for radars not estimable)."""
    al, k, R = problem.al, problem.k, len(active)
    sel, d, e_t = groups.sel, fit.delta.reshape(R, k), fit.e_t
    inc = Biases(np.where(active, d[:, 0], 0.0), np.where(active, d[:, 1], 0.0),
                 np.where(active, d[:, 2], 0.0) if k == 3 else np.zeros(R))
    g_res = np.full(al.n_groups, np.nan)
    g_res[sel] = e_t
    n_frag_used = int(len(np.unique(al.g_fid[sel])))
    dof = max(len(sel) - n_frag_used - int(active.sum()) * k, 1)
    chi2 = float(np.nansum(problem.base_weights() * e_t ** 2) / dof)
    rms = float(np.sqrt(np.nanmean(e_t ** 2))) if np.isfinite(e_t).any() else float("nan")
    return Increment(inc, fit.cov, active.copy(), reason, groups.n_fragments, fit.cost, rms,
                     fit.variance_factor, chi2, len(sel), n_frag_used, k, g_res, paper_weights, geometry_judged,
                     fit.groups_not_finite, fit.damped_steps)
