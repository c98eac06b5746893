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
(:mod:`pipeline.estimate.observability`); a radar with a bias anchor is not
ruled out for lack of fragments alone.  The robust estimator also solves the
run's global parameters (refractivity, height model: those judged observable
once per run, :func:`pipeline.estimate.joint.select_observable`) and the
per-aircraft range offsets (:mod:`pipeline.estimate.joint`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.estimate import joint as joint_mod
from pipeline.estimate import observability as obs
from pipeline.estimate.anchors import Anchors
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.solve_base import Estimator, Problem, local_fragments
from pipeline.estimate.solve_normal import order_in_halves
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
    cov_model: np.ndarray | None = None  # (R*k, R*k) robust: not clustered (inverse normal x variance factor)
    global_names: list = field(default_factory=list)   # global parameters estimated (pipeline.estimate.joint)
    global_delta: np.ndarray = field(default_factory=lambda: np.zeros(0))   # their increments (units: GLOBALS)
    global_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    fixed_globals: dict = field(default_factory=dict)  # candidates kept at their settings: name -> why
    fragment_range_offset_m: np.ndarray | None = None  # (F,) aircraft range offset of each fragment, m (0: none)
    aircraft_ids: np.ndarray | None = None        # aircraft of the offsets below
    aircraft_offset_m: np.ndarray | None = None   # their range offsets (transponder delay), m
    aircraft_sigma_m: np.ndarray | None = None
    groups_made: dict | None = field(default=None, repr=False)   # the accepted problem's groups_made():
                                                                  # the next increment's takes it over
    robust_state: object = field(default=None, repr=False)  # robust: solve_robust.RobustState, the next
                                                             # increment's fit starts from it
    rounds: int = 0                      # robust: IRLS rounds of the accepted fit

    def __getstate__(self):
        # What the next increment of the same process takes over (threads' pool, buffers, the
        # fit's weights) is no part of the result: not pickled (e.g. to or from a Dask worker).
        return {**self.__dict__, "groups_made": None, "robust_state": None}

    def global_sigma(self, name: str) -> float:
        i = self.global_names.index(name)
        v = self.global_cov[i, i]
        return float(np.sqrt(v)) if np.isfinite(v) else float("nan")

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
                    judge_geometry: bool = True, final: bool = False,
                    joint: joint_mod.JointSetup | None = None, anchors: Anchors | None = None,
                    previous: Increment | None = None) -> Increment:
    """Solve for the increment of all estimable radars' biases from one alignment.

    ``excluded`` maps radar index -> reason for radars already judged not
    estimable (their fragments are left out).  With ``judge_geometry`` the
    standard errors are held against the limits once the solve has
    converged (its increment below the tolerances) or on the ``final``
    iteration: the first iterations' errors, before the big biases are
    corrected, are no verdict.  The verdict is made once, on the solve with
    every candidate radar (``Increment.geometry_judged`` says it was made).
    ``paper_weights``: the paper estimator's first-iteration weights
    (``Increment.paper_weights``).  ``joint``: the run's joint terms
    (:func:`pipeline.estimate.joint.setup`; None: made from the settings,
    without pressure-only plots); its observable global parameters are judged
    on the first call and kept in it.  ``anchors`` (or ``joint.anchors``):
    priors on radars' total biases and on global parameters.  ``previous``: the
    run's previous increment; what its problem made from its groups alone
    (fragments, aircraft, the normal equations' layout) serves this one when
    the groups are the same (:meth:`Problem.take_over`), and the robust fit starts
    from the weights it ended with (:func:`pipeline.estimate.solve_robust._start_weights`).

    The judging is a loop of named steps (:mod:`pipeline.estimate.observability`):
    each pass either accepts its solve or rules out at least one radar and
    solves again without it.
    """
    R = len(network)
    k = 3 if settings.estimate_range_gain else 2
    if joint is None:
        joint = joint_mod.setup(None, network, settings, anchors)
    elif anchors is not None:
        joint.anchors = anchors
    paper = settings.estimator == "paper"
    anchored = {a.radar for a in joint.anchors.bias} if joint.anchors else set()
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
        ruled_out = obs.judge_overlap(groups, active, settings, anchored)
        if not ruled_out:
            # Sorted by radar within two halves of the fragments: the model's parts and
            # the normal equations' halves are then slices of the groups.
            fid_local, n_frag, _ = local_fragments(al, groups.sel)
            sel = groups.sel[order_in_halves(fid_local, n_frag, al.g_radar[groups.sel])]
            judged = None
            if not paper and joint.names is None:
                joint.names, joint.fixed_reason, judged = _judge_globals(network, biases, al, sel, k, settings,
                                                                         joint, active)
            names = [] if paper else list(joint.names)
            mask = np.r_[np.repeat(active, k), np.ones(len(names), bool)]
            # All candidates observable: the judged problem is this one (its model made once).
            problem = (judged if judged is not None and judged.global_names == names else
                       Problem(network, biases, al, sel, k, settings, mask, None if paper else joint, names))
            problem.take_over(previous.groups_made if previous is not None else None)
            # A later increment's fit starts from the previous one's state (solve_robust._start_weights).
            problem.warm = previous.robust_state if previous is not None else None
            problem.last = final
            fit = estimator.fit(problem)
            nRk = R * k
            sig = np.sqrt(np.abs(np.diag(fit.cov)[:nRk])).reshape(R, k)
            ruled_out = obs.judge_separable(sig, _radar_information(fit.normal, mask, nRk), mask[:nRk],
                                            active, k)
        if not ruled_out and judge_geometry and not geometry_judged and (
                final or _negligible(fit.delta, problem, active, settings)):
            # Judged once, on the solve with every candidate radar: leaving a
            # radar out weakens its neighbours, and re-judging them after each
            # removal would peel a network apart.
            geometry_judged = True
            ruled_out = obs.judge_geometry(sig, active, settings)
        if not ruled_out:
            return _increment(problem, groups, active, reason, fit, getattr(estimator, "frozen", None),
                              geometry_judged, joint)
        for r, why in ruled_out.items():
            reason[r] = why
    R_k = R * k
    return Increment(Biases.zeros(R), np.full((R_k, R_k), np.nan), np.zeros(R, bool), reason,
                     np.zeros(R, np.int64), float("nan"), float("nan"), float("nan"), float("nan"), 0, 0, k,
                     np.full(al.n_groups, np.nan), fragment_range_offset_m=np.zeros(al.n_fragments))


def _judge_globals(network, biases, al, sel, k, settings, joint, active):
    """(observable global parameters, why the other candidates stay fixed, the problem with every
    candidate), from the information at the current point with every candidate (one linearisation,
    the aircraft offsets eliminated)."""
    names = list(joint.candidates)
    if not names:
        return [], {}, None
    mask = np.r_[np.repeat(active, k), np.ones(len(names), bool)]
    problem = Problem(network, biases, al, sel, k, settings, mask, joint, names)
    ridx, e_fun, jac_fun, jacg_fun = problem.model()
    layout = problem.layout()
    sigma_a = problem.transponder_sigma_m()
    zeros = np.zeros(len(sel))
    d_glob = np.zeros(len(names))
    a = zeros if sigma_a > 0 else None      # the robust fit's first point, exactly: it reuses this evaluation
    e = e_fun(zeros, zeros, zeros, d_glob, a)
    J, Jg = jac_fun(zeros, zeros, zeros, e, d_glob, a), jacg_fun(zeros, zeros, zeros, e, d_glob, a)
    ok = np.isfinite(e) & np.isfinite(J).all(axis=1) & np.isfinite(Jg).all(axis=1)
    w = np.where(ok, problem.base_weights(), 0.0)
    anchor = joint_mod.anchor_terms(joint.anchors, network, biases, k, names) if joint.anchors else None
    Jo = np.where(ok[:, None], J, 0.0)
    n_air = problem.aircraft()[1]
    ne = layout.normal_equations(Jo, np.where(ok[:, None], Jg, 0.0), Jo[:, 1], np.where(ok, e, 0.0), w,
                                 np.zeros(n_air), anchor, np.zeros(problem.n_params))
    # The cold fit's first round builds these same equations (the origin, the base weights).
    problem.origin_normal = ne
    return (*joint_mod.judge(joint, ne.N, np.repeat(active, k)), problem)


def _radar_information(N: np.ndarray, mask: np.ndarray, nRk: int) -> np.ndarray:
    """The radar block of the normal matrix with the (active) global parameters eliminated."""
    if N.shape[0] == nRk:
        return N
    g = np.flatnonzero(mask[nRk:]) + nRk
    Nrr, Nrg, Ngg = N[:nRk, :nRk], N[:nRk, g], N[np.ix_(g, g)]
    try:
        return Nrr - Nrg @ np.linalg.solve(Ngg, Nrg.T)
    except np.linalg.LinAlgError:
        return Nrr


def _negligible(delta: np.ndarray, problem, active: np.ndarray, settings) -> bool:
    """The active parameters' increments are below the tolerances: the solve has converged."""
    nRk = problem.n_radar_params
    d = delta[:nRk].reshape(-1, problem.k)
    glob_ok = bool(np.all(np.abs(delta[nRk:]) * problem.param_scale()[nRk:] < 1.0))
    return bool(np.max(np.abs(d[active, 0]), initial=0.0) < settings.tol_azimuth_deg
                and np.max(np.abs(d[active, 1]), initial=0.0) < settings.tol_range_m) and glob_ok


def _increment(problem, groups, active, reason, fit, paper_weights, geometry_judged, joint):
    """The accepted fit as an Increment (zero increment for radars not estimable)."""
    al, k, R = problem.al, problem.k, len(active)
    nRk = R * k
    sel, d, e_t = problem.sel, fit.delta[:nRk].reshape(R, k), fit.e_t
    inc = Biases(np.where(active, d[:, 0], 0.0), np.where(active, d[:, 1], 0.0),
                 np.where(active, d[:, 2], 0.0) if k == 3 else np.zeros(R))
    g_res = np.full(al.n_groups, np.nan)
    g_res[sel] = e_t
    n_frag_used = problem.fragments()[1]
    dof = max(len(sel) - n_frag_used - int(active.sum()) * k, 1)
    chi2 = float(np.nansum(problem.base_weights() * e_t ** 2) / dof)
    rms = float(np.sqrt(np.nanmean(e_t ** 2))) if np.isfinite(e_t).any() else float("nan")
    out = Increment(inc, fit.cov[:nRk, :nRk], active.copy(), reason, groups.n_fragments, fit.cost, rms,
                    fit.variance_factor, chi2, len(sel), n_frag_used, k, g_res, paper_weights, geometry_judged,
                    fit.groups_not_finite, fit.damped_steps,
                    cov_model=None if fit.cov_model is None else fit.cov_model[:nRk, :nRk],
                    global_names=list(problem.global_names), global_delta=fit.delta[nRk:].copy(),
                    global_cov=fit.cov[nRk:, nRk:].copy(), fixed_globals=dict(joint.fixed_reason),
                    fragment_range_offset_m=np.zeros(al.n_fragments))
    if fit.aircraft_offset_m is not None:
        index, _, ids = problem.aircraft()
        out.aircraft_ids, out.aircraft_offset_m, out.aircraft_sigma_m = ids, fit.aircraft_offset_m, fit.aircraft_sigma_m
        out.fragment_range_offset_m = _fragment_offsets_m(problem.fragment_keys(), ids, fit.aircraft_offset_m,
                                                          (al.g_fid[sel], index))
    out.groups_made = problem.groups_made()
    out.robust_state, out.rounds = fit.state, fit.rounds
    return out


def _fragment_offsets_m(keys, ids, offset_m, known_of=None) -> np.ndarray:
    """(F,) the range offset of each fragment's aircraft among ``ids`` (sorted keys), 0 for the others;
    ``keys`` (F,) the fragments' aircraft keys.  ``known_of``: (fragments, their aircraft's positions
    in ``ids``), fragments whose aircraft is known (the fit's own): only the others' keys are looked up."""
    if not len(ids):
        return np.zeros(len(keys))
    offset_m = np.asarray(offset_m, dtype=float)
    out = np.zeros(len(keys))
    rest = np.arange(len(keys))
    if known_of is not None:
        out[known_of[0]] = offset_m[known_of[1]]
        searched = np.ones(len(keys), dtype=bool)
        searched[known_of[0]] = False
        rest = np.flatnonzero(searched)
    known = np.asarray(ids).astype(str)
    pos = np.minimum(np.searchsorted(known, keys[rest]), len(known) - 1)
    out[rest] = np.where(known[pos] == keys[rest], offset_m[pos], 0.0)
    return out
