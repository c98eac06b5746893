"""The default estimator ("robust"): weighted GLS on the per-radar cross-track coordinates.

Each group's coordinate is weighted by its modelled variance; the nuisance
line position ``mu_f`` is eliminated by weighted centring within the
fragment (equivalent to using all pairs D_ij with their correct covariance,
without counting a radar's noise twice); Huber-reweighted (IRLS) against bad
fragments; damped Gauss-Newton (Levenberg-Marquardt) on the exact model; a later
increment of the run starts from the weights the previous one ended with
(:func:`_start_weights`), and the rounds stop on bounds of what the weights can
still move (:mod:`pipeline.estimate.solve_stopping`).  Beside the radars' biases
it solves the global parameters of the problem (refractivity, height model)
and, as a nuisance eliminated per aircraft, each aircraft's range offset with
its prior (:mod:`pipeline.estimate.solve_normal`; rounds whose weights barely
moved keep the last normal matrix, :mod:`pipeline.estimate.solve_frozen`);
anchors add their quadratic costs.  Standard errors clustered by aircraft (sandwich;
``cluster_standard_errors``), else the inverse normal matrix times the
residual variance factor (``Fit.cov_model``, always given).

No step may poison the solve: a trial step is accepted only where it lowers
the weighted cost (on the groups whose model is finite at both points);
otherwise it is damped (Marquardt: ``N + lambda diag(N)``) and tried again.
A group whose model is not finite at the current point (a corrected slant
range below its height difference, where no position exists) is left out of
that step and counted (``Fit.groups_not_finite``).  A normal matrix that is still not
finite is a bug (:class:`SolverBug`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.estimate import joint as joint_mod
from pipeline.estimate.solve_base import Fit, Problem, SolverBug, centre_in_fragments, param_vectors
from pipeline.estimate.solve_frozen import current_weights, gradient_round, on_halves
from pipeline.estimate.solve_frozen import robust_weights as _robust_weights
from pipeline.estimate.solve_stopping import information_change, settled
from pipeline.estimate.solve_stopping import moved as moved_from
from pipeline.estimate.solve_normal import aircraft_step, clustered_covariance

# Steps below LINEAR_STEP_LIMIT tolerances (0.02 deg, 50 m) on the model's linear
# prediction instead of an exact evaluation each: its second-order term there is about
# 1 cm, a few 1e-3 of the smallest modelled sigma of a group (the exact model decides
# at convergence).  False: every step evaluated (the releases before).
LINEAR_STEPS = True
LINEAR_STEP_LIMIT = 1000.0
AGREEMENT_SIGMA = 1e-3           # exact and predicted model within this many modelled sigmas: converged
# How a round loop stops (solve_stopping.settled): "bounds", when what the weights still have to
# change can move the step by less than STOP_STEP tolerances and the covariance by less than
# STOP_COVARIANCE relative; "fixed", the releases before: the step below CONVERGED_STEP
# tolerances and no Huber weight moved by more than CONVERGED_WEIGHTS.
STOPPING = "bounds"
STOP_STEP = 0.1
STOP_COVARIANCE = 1e-4
CONVERGED_STEP = 0.05
CONVERGED_WEIGHTS = 1e-2
MAX_ROUNDS = 30
# A later increment starts from where the previous one ended (_start_weights); False: every
# increment cold (the releases before).
WARM_START = True
# Within this many tolerances of the last exact evaluation (and of the Jacobian's point) the
# linear prediction is the model (its second-order term ~1e-4 of LINEAR_STEP_LIMIT's 1 cm) and
# the Jacobian the solution's: neither is made again there.  -1: always (the releases before).
EXACT_MOVE = 10.0
# Each round solves with the weights of its own point (False: of the previous round's point,
# the releases before).  A cold fit's first round solves unweighted, as before.
CURRENT_WEIGHTS = True
# A fit whose increment exceeds this many tolerances is provisional unless it is the run's last
# (Problem.last): the run iterates again, and the next increment re-linearises at the new
# biases, so it stops on the linear model without an exact evaluation and a new Jacobian at
# its solution.  0: every fit converged on the exact model (the releases before).
PROVISIONAL_MOVE = 30.0
PROVISIONAL_STOP = 1e-4    # its rounds stop within this share of its increment (STOP_STEP at least)
# A predicted round whose weights moved no parameter's information by more than this (relative)
# since the last full build keeps its normal matrix (solve_frozen); 0: every round built.
FROZEN_INFORMATION = 0.05
# An exact build with the Jacobian and the weights of the last full one keeps its normal matrix
# (_exact_build); False: every exact build whole (the releases before).
KEEP_BUILT_MATRIX = True
MAX_DAMPING_TRIES = 12           # lambda up to 1e8 x diag(N): the step is then ~1e-8 of Gauss-Newton's
LAMBDA_FIRST = 1e-3


@dataclass
class RobustState:
    """What a robust fit leaves the next increment of the run (``Increment.robust_state``).

    ``rw`` (G,) the Huber weights it ended with (on its groups: the next
    problem's when ``Problem.same_groups``); ``moved``: the largest parameter
    increment it made, in tolerances (``Problem.param_scale``).
    """

    rw: np.ndarray
    moved: float


def _start_weights(problem: Problem, e, w0, fid_local, n_frag) -> np.ndarray:
    """(G,) the Huber weights a fit starts from.

    The run's first increment (``problem.warm`` None): all 1, the cold start.  A
    later increment starts where the previous one ended, at the same biases:
    on the same groups, after an increment within the model's linear range
    (LINEAR_STEP_LIMIT tolerances), its weights hold there (the alignment moved
    with biases it could follow); otherwise (groups re-formed, or the previous
    increment moved far, which re-forms the alignment's outliers) the weights
    of the residuals at the start, the ones a cold start's second round takes.
    Huber's cost is convex in the residuals: where a fit starts moves only how
    many rounds it takes, not where it stops (to the stopping rule's bounds).
    """
    warm = problem.warm
    if warm is None:
        return np.ones(len(e))
    if warm.moved <= LINEAR_STEP_LIMIT and problem.same_groups:
        return warm.rw.copy()
    if CURRENT_WEIGHTS:              # (the first round weighs them)
        return np.ones(len(e))
    ok = np.isfinite(e)
    w = np.where(ok, w0, 0.0)
    e_t, W_f = centre_in_fragments(fid_local, w, np.where(ok, e, 0.0), n_frag)
    return np.where(ok, _robust_weights(e_t, w, W_f[fid_local], np.sqrt(w0), problem.settings.huber_k), 1.0)


def _kept_matrix_holds(w, w_built, J, Jg, ne, mask, k) -> bool:
    """The weights ``w`` moved no parameter's information by FROZEN_INFORMATION (relative) from
    the build's ``w_built`` (those of ``ne``)."""
    changed = np.flatnonzero(w != w_built)
    if len(changed) > len(w) // 4:       # (the early rounds: re-weighted throughout)
        return False
    dw = np.abs(w[changed] - w_built[changed])
    return information_change(changed, dw, J, Jg, ne, mask, k) < FROZEN_INFORMATION


def _provisional(problem, total) -> bool:
    """A fit whose increment is ``total`` tolerances is provisional (PROVISIONAL_MOVE)."""
    return PROVISIONAL_MOVE > 0 and not problem.last and total > PROVISIONAL_MOVE


def _covariance(N, mask, s2):
    """Inverse normal matrix on the active parameters times the variance factor; NaN if ill-conditioned."""
    P = N.shape[0]
    cov = np.full((P, P), np.nan)
    Nm = N[np.ix_(mask, mask)]
    try:
        cond_ok = np.linalg.cond(Nm) < 1e14
        cov[np.ix_(mask, mask)] = np.linalg.inv(Nm) * max(s2, 1e-12) if cond_ok else np.nan
    except np.linalg.LinAlgError:
        pass
    return cov


def _finite_rows(e, J=None):
    """Groups whose model value (and Jacobian row) is finite."""
    ok = np.isfinite(e)
    return ok if J is None else ok & np.isfinite(J).all(axis=1)


def _weighted_cost(e, w, fid_local, n_frag):
    """sum w e_t^2 of the centred residuals (the IRLS surrogate of the Huber cost), m^2/m^2."""
    e_t, _ = centre_in_fragments(fid_local, w, e, n_frag)
    return float(np.sum(w * e_t * e_t))


def _damped_step(Nm, g, lam):
    """Solve (N + lam diag(N)) step = -g; lam = 0 is the Gauss-Newton step."""
    A = Nm + lam * np.diag(np.diag(Nm))
    try:
        return -np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return -np.linalg.lstsq(A, g, rcond=None)[0]


class RobustGLS:
    """IRLS Gauss-Newton on the Huber cost of the centred, weighted residuals."""

    name = "robust"

    def fit(self, problem: Problem) -> Fit:
        al, sel, k, settings, mask = problem.al, problem.sel, problem.k, problem.settings, problem.mask
        P, nR = problem.n_params, problem.n_radar_params
        fid_local, n_frag = problem.fragments()
        ridx, e_fun, jac_fun, jacg_fun = problem.model()
        air_index, n_air, _ids = problem.aircraft()
        layout = problem.layout()
        air = layout.air
        anchor = (joint_mod.anchor_terms(problem.joint.anchors, problem.network, problem.biases, k,
                                         problem.global_names)
                  if problem.joint is not None and problem.joint.anchors else None)
        ev = _Evaluator(e_fun, jac_fun, jacg_fun, ridx, k, nR, air, layout)
        w0 = problem.base_weights()
        sqrt_w0 = np.sqrt(w0)
        scale = problem.param_scale()
        delta = np.zeros(P)
        a = np.zeros(n_air) if air is not None else None
        J = Jg = j_at = None             # the Jacobian and the point it was made at
        big_step = True
        left_out = np.zeros(len(sel), dtype=bool)    # groups left out of some step
        n_damped = 0
        e = ev.e(delta, a)
        exact = True                     # e is the exact model at delta (else its linear prediction)
        exact_at = (delta.copy(), a)     # the point of the last exact evaluation
        rw = _start_weights(problem, e, w0, fid_local, n_frag) if WARM_START else np.ones(len(sel))
        last_step = np.inf
        built = None                     # (the last full build, its Jacobian's point, its weights)
        for it in range(MAX_ROUNDS):
            moved = np.inf if j_at is None else np.max(np.abs(delta - j_at)[mask] * scale[mask], initial=0.0)
            # (Without linear steps: a new Jacobian after each step above a tolerance, as before them.)
            if (exact and moved > 1.0) if LINEAR_STEPS else (big_step or J is None):
                # The model is nearly linear within a tolerance: keep the Jacobian then.
                J, Jg = ev.jac(delta, a, e)
                j_at = delta.copy()
                j_finite = np.isfinite(J).all(axis=1) & np.isfinite(Jg).all(axis=1)
            ok = np.isfinite(e) & j_finite
            left_out |= ~ok
            w = w0 * rw
            if ok.all():                 # (the usual case: nothing to zero)
                e_ok, J_ok, Jg_ok = e, J, Jg
            else:
                w = np.where(ok, w, 0.0)
                e_ok, J_ok, Jg_ok = np.where(ok, e, 0.0), np.where(ok[:, None], J, 0.0), np.where(ok[:, None], Jg, 0.0)
            if CURRENT_WEIGHTS and (it > 0 or problem.warm is not None):
                # This point's weights for this round's solve: weights a round late (the releases
                # before) contract only as fast as the square root of these, every other round.
                rw_cur = current_weights(layout, e_ok, w, sqrt_w0, settings.huber_k, ok, rw)
                d_rw, rw = rw_cur - rw, rw_cur
                w = np.where(ok, w0 * rw, 0.0)
            if it == 0 and problem.warm is None and problem.origin_normal is not None:
                # A cold fit's first round is at the origin with the base weights: the equations the
                # judging of the globals built there (solve._judge_globals), the same bits.
                ne = problem.origin_normal
                built = (ne, j_at, w)
            elif (FROZEN_INFORMATION > 0 and built is not None and built[1] is j_at and not exact and ok.all()
                    and _kept_matrix_holds(w, built[2], J, Jg, built[0], mask, k)):
                # Predicted rounds on the same Jacobian whose weights moved the information
                # little: the last build's normal matrix (solve_frozen).
                ne = gradient_round(layout, built[0], J_ok, Jg_ok, J_ok[:, 1], e_ok, w, a, anchor, delta)
            else:
                ne = _exact_build(layout, built if built is not None and built[1] is j_at else None, J_ok, Jg_ok,
                                  e_ok, w, a, anchor, delta)
                built = (ne, j_at, w)
            Nm = ne.N[np.ix_(mask, mask)]
            if not (np.isfinite(Nm).all() and np.isfinite(ne.grad).all()):
                raise SolverBug("the normal matrix is not finite although every non-finite group was left out")
            if not CURRENT_WEIGHTS:
                rw_new = np.where(ok, _robust_weights(ne.e_t, w, ne.W_f[fid_local], sqrt_w0, settings.huber_k), rw)
                d_rw = rw_new - rw
            else:
                rw_new = rw
                if it == 0 and problem.warm is None:
                    d_rw = np.ones(len(rw))      # the cold start's first round: its weights are all to come
            linear = (J, Jg, scale[mask]) if LINEAR_STEPS and ok.all() else None
            step, step_a, tries, e_next, exact_next = self._accepted_step(
                ev, delta, a, mask, ne, e_ok, w, ok, fid_local, n_frag, air, anchor, linear)
            # The model at the accepted point was evaluated to accept it: not again.
            if e_next is not None:
                e, exact = e_next, exact_next
            n_damped += tries
            delta[mask] += step
            if a is not None:
                a = a + step_a
            if e_next is not None and exact_next:
                exact_at = (delta.copy(), a)
            step_scaled = np.max(np.abs(step) * scale[mask], initial=0.0)
            big_step = step_scaled > 1.0
            if STOPPING == "fixed":
                converged = step_scaled < CONVERGED_STEP and np.max(np.abs(d_rw), initial=0.0) < CONVERGED_WEIGHTS
            else:
                # A provisional fit (below) stops within PROVISIONAL_STOP of its increment: the next
                # one, after the run's next alignment, moves by about a thousandth of it anyway.
                total = np.max(np.abs(delta[mask]) * scale[mask], initial=0.0)
                bounds = ((max(STOP_STEP, PROVISIONAL_STOP * total), np.inf) if _provisional(problem, total)
                          else (STOP_STEP, STOP_COVARIANCE))
                converged = settled(step_scaled, last_step, d_rw, w0, w, J_ok, Jg_ok, ne, mask, k, *bounds)
            last_step = step_scaled
            rw = rw_new
            provisional = _provisional(problem, np.max(np.abs(delta[mask]) * scale[mask], initial=0.0))
            if converged and it > 0 and not provisional:
                # Converged on predictions: the exact model decides.  The iterations go
                # on from it, with its Jacobian, unless it agrees with the prediction
                # and the Jacobian was made within a tolerance of this point (where it
                # was made moves the fixed point by ~1e-2 tolerance at 10).  Within
                # EXACT_MOVE tolerances of the last exact evaluation the prediction is exact.
                if not exact and moved_from(delta, a, *exact_at, mask, scale, settings) > EXACT_MOVE:
                    e_lin, e = e, ev.e(delta, a)
                    exact = True
                    exact_at = (delta.copy(), a)
                    converged = _agrees(e, e_lin, w0)
                converged = converged and np.max(np.abs(delta - j_at)[mask] * scale[mask], initial=0.0) <= 1.0
            if converged and it > 0:
                break
        kept_jacobian = None
        if provisional:
            # The run aligns again and re-linearises at these biases: the linear model's solution,
            # its residuals predicted (within ~1 mm at 300 tolerances) and its last Jacobian.
            kept_jacobian = (J, Jg)
        elif not exact and moved_from(delta, a, *exact_at, mask, scale, settings) > EXACT_MOVE:
            e = ev.e(delta, a)
        elif np.max(np.abs(delta - j_at)[mask] * scale[mask], initial=0.0) <= EXACT_MOVE:
            # The Jacobian made within EXACT_MOVE tolerances of the solution serves as its Jacobian
            # (the covariance moves by ~2e-8 relative on the test simulation's tight fit).
            kept_jacobian = (J, Jg)
        # The last full build, when it was on the Jacobian the solution keeps: its normal matrix is the
        # solution's if the weights are the same (_final).
        kept_build = built if kept_jacobian is not None and built is not None and built[1] is j_at else None
        fit = self._final(problem, ev, layout, e, delta, a, rw, anchor, left_out, n_damped, (air_index, n_air),
                          kept_jacobian, kept_build)
        fit.rounds = it + 1
        fit.state = RobustState(rw, float(np.max(np.abs(delta[mask]) * scale[mask], initial=0.0)))
        return fit

    @staticmethod
    def _accepted_step(ev, delta, a, mask, ne, e, w, ok, fid_local, n_frag, air, anchor, linear=None):
        """(step of the active parameters, step of the aircraft offsets, rejected tries, model there,
        whether that model is exact).

        ``linear`` (J, Jg, scale of the active parameters): a Gauss-Newton step
        below LINEAR_STEP_LIMIT tolerances is taken without evaluating the model, which
        is then its linear prediction ``e + J step`` (the cost of the linearised
        model falls by construction).  Otherwise:

        Gauss-Newton first, damped until the cost (weighted residuals, the
        aircraft prior and the anchors) falls.  The cost is compared on the
        groups finite both now and at the trial point; a group whose model is
        not finite at the trial point is left out of this comparison, and of
        the next step (where it is counted).  A relative 1e-12 of slack allows
        for rounding at convergence.  No acceptable trial: no step (and None
        for the model, which is then the current one).
        """
        Nm, g = ne.N[np.ix_(mask, mask)], ne.grad[mask]
        lam = 0.0
        for tries in range(MAX_DAMPING_TRIES + 1):
            step = _damped_step(Nm, g, lam)
            if np.isfinite(step).all():
                trial = delta.copy()
                trial[mask] += step
                full = np.zeros(len(delta))
                full[mask] = step
                step_a = aircraft_step(ne, full)
                if (linear is not None and tries == 0
                        and np.max(np.abs(step) * linear[2], initial=0.0) <= LINEAR_STEP_LIMIT):
                    return step, step_a, 0, ev.predict(e, linear[0], linear[1], full, step_a), False
                a_try = None if a is None else a + step_a
                e_try = ev.e(trial, a_try)
                both = ok & np.isfinite(e_try)
                w_both = np.where(both, w, 0.0)
                cost_now = _weighted_cost(e, w_both, fid_local, n_frag) + _prior_cost(delta, a, air, anchor)
                cost_try = (_weighted_cost(np.where(both, e_try, 0.0), w_both, fid_local, n_frag)
                            + _prior_cost(trial, a_try, air, anchor))
                if cost_try <= cost_now * (1.0 + 1e-12) + 1e-12:
                    return step, step_a, tries, e_try, True
            lam = LAMBDA_FIRST if lam == 0.0 else lam * 10.0
        return (np.zeros(int(mask.sum())), (None if a is None else np.zeros(len(a))), MAX_DAMPING_TRIES + 1,
                None, True)

    @staticmethod
    def _final(problem, ev, layout, e, delta, a, rw, anchor, left_out, n_damped, aircraft,
               kept_jacobian=None, kept_build=None) -> Fit:
        """Normal matrix, residuals, variance factor, covariances and Huber cost at the solution.

        ``e``: the model at the solution; ``aircraft``: (index, count) of the fit's aircraft;
        ``kept_jacobian``: (J, Jg) made within EXACT_MOVE tolerances of it (else made here);
        ``kept_build``: (normal equations, the Jacobian's point, weights) of the rounds' last full
        build on that Jacobian, or None.  Where its weights are the solution's, its normal
        matrix is the solution's (it depends on the Jacobian and the weights alone): only what the
        residuals move is summed again (:func:`~pipeline.estimate.solve_frozen.gradient_round`).
        """
        air, n_frag = layout.air, layout.n_frag
        sel, k, mask, hk = problem.sel, problem.k, problem.mask, problem.settings.huber_k
        w0 = problem.base_weights()
        J, Jg = kept_jacobian if kept_jacobian is not None else ev.jac(delta, a, e)
        ok = _finite_rows(e, np.concatenate([J, Jg], axis=1))
        left_out |= ~ok
        w = np.where(ok, w0 * rw, 0.0)
        Jo = np.where(ok[:, None], J, 0.0)
        ne = _exact_build(layout, kept_build, Jo, np.where(ok[:, None], Jg, 0.0), np.where(ok, e, 0.0), w, a, anchor,
                          delta)
        if not np.isfinite(ne.N[np.ix_(mask, mask)]).all():
            raise SolverBug("the final normal matrix is not finite although every non-finite group was left out")
        e_t = np.where(ok, ne.e_t, np.nan)
        # Aircraft offsets held by their prior use up less than a degree of freedom each.
        n_air_eff = float(np.sum(1.0 - air.inv_prior / ne.N_aa)) if air is not None else 0.0
        dof = max(int(ok.sum()) - n_frag - int(mask.sum()) - n_air_eff, 1.0)
        s2 = float(np.nansum(w * e_t * e_t) / dof)
        z = np.abs(e_t[ok]) * np.sqrt(w0[ok])
        cost = float(np.sum(np.where(z <= hk, 0.5 * z * z, hk * z - 0.5 * hk * hk)))
        cov_model = _covariance(ne.N, mask, s2)
        air_idx, n_air = aircraft
        cov = cov_model
        if problem.settings.cluster_standard_errors and n_air > 1:
            cov = clustered_covariance(ne, w, air_idx, n_air, mask, None if anchor is None else anchor[0],
                                       air, a)
        a_sigma = np.sqrt(max(s2, 1e-12) / ne.N_aa) if air is not None else None
        return Fit(delta, cov, ne.N, e_t, cost, s2, int(left_out.sum()), n_damped, cov_model, a, a_sigma,
                   air_idx)


class _Evaluator:
    """The model at a point (theta, aircraft offsets) of the flat parameter vectors."""

    def __init__(self, e_fun, jac_fun, jacg_fun, ridx, k, n_radar_params, air, layout):
        self.e_fun, self.jac_fun, self.jacg_fun = e_fun, jac_fun, jacg_fun
        self.ridx, self.k, self.nR, self.air, self.layout = ridx, k, n_radar_params, air, layout

    def _args(self, delta, a):
        return (param_vectors(delta[:self.nR], self.ridx, self.k), delta[self.nR:],
                None if a is None else a[self.air.index])

    def e(self, delta, a):
        args, d_glob, a_g = self._args(delta, a)
        return self.e_fun(*args, d_glob, a_g)

    def jac(self, delta, a, e0):
        args, d_glob, a_g = self._args(delta, a)
        return self.jac_fun(*args, e0, d_glob, a_g), self.jacg_fun(*args, e0, d_glob, a_g)

    def predict(self, e, J, Jg, step, step_a):
        """The model's linear prediction after a step (theta ``step`` (P,), aircraft ``step_a``), on the
        layout's halves (each group's value alone: the same bits)."""
        per_radar = step[:self.nR].reshape(-1, self.k)
        out = np.empty(len(e))

        def half(_part, rows):
            o = e[rows].copy()
            ridx = self.ridx[rows]
            # Column by column: an einsum over (G, k) costs several times more.
            for i in range(self.k):
                o += J[rows, i] * per_radar[ridx, i]
            for j in range(Jg.shape[1]):
                o += Jg[rows, j] * step[self.nR + j]
            if step_a is not None:
                o += J[rows, 1] * step_a[self.air.index[rows]]
            out[rows] = o
        on_halves(self.layout, half)
        return out


def _exact_build(layout, kept, J, Jg, e, w, a, anchor, delta):
    """The normal equations at ``e`` under the weights ``w`` (rows left out zeroed in all four), exact.

    ``kept``: (normal equations, the Jacobian's point, weights) of the last full build on this
    Jacobian, or None.  The normal matrix depends on the Jacobian and the weights alone: with
    that build's weights it is this one's, and only what the residuals move is summed again
    (:func:`~pipeline.estimate.solve_frozen.gradient_round`).  Else the layout builds them.
    """
    if KEEP_BUILT_MATRIX and kept is not None and np.array_equal(w, kept[2]):
        return gradient_round(layout, kept[0], J, Jg, J[:, 1], e, w, a, anchor, delta)
    return layout.normal_equations(J, Jg, J[:, 1], e, w, a, anchor, delta)


def _agrees(e_exact, e_predicted, w0) -> bool:
    """The exact model and its prediction agree within AGREEMENT_SIGMA modelled sigmas where finite."""
    d = np.abs(e_exact - e_predicted) * np.sqrt(w0)
    return bool(np.all(np.isfinite(e_exact) == np.isfinite(e_predicted))
                and np.max(d[np.isfinite(d)], initial=0.0) < AGREEMENT_SIGMA)


def _prior_cost(delta, a, air, anchor) -> float:
    """The aircraft prior's and the anchors' part of the cost (chi^2 units)."""
    c = 0.0
    if a is not None and air is not None:
        c += air.inv_prior * float(a @ a)
    if anchor is not None:
        A_info, r0 = anchor
        r = r0 + delta
        c += float(r @ A_info @ r)
    return c
