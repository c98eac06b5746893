"""The default estimator ("robust"): weighted GLS on the per-radar cross-track coordinates.

Each group's coordinate is weighted by its modelled variance; the nuisance
line position ``mu_f`` is eliminated by weighted centring within the
fragment (equivalent to using all pairs D_ij with their correct covariance,
without counting a radar's noise twice); Huber-reweighted (IRLS) against bad
fragments; damped Gauss-Newton (Levenberg-Marquardt) on the exact model.
Standard errors from the inverse normal matrix times the residual variance
factor.

No step may poison the solve: a trial step is accepted only where it lowers
the weighted cost (on the groups whose model is finite at both points);
otherwise it is damped (Marquardt: ``N + lambda diag(N)``) and tried again.
A group whose model is not finite at the current point (a corrected slant
range below its height difference, where no position exists) is left out of
that step and counted (``Fit.groups_not_finite``).  A normal matrix that is still not
finite is a bug (:class:`SolverBug`).
"""
from __future__ import annotations

import numpy as np
from scipy import sparse

from pipeline.estimate.solve_base import Fit, Problem, SolverBug, centre_in_fragments, model, param_vectors

MAX_DAMPING_TRIES = 12           # lambda up to 1e8 x diag(N): the step is then ~1e-8 of Gauss-Newton's
LAMBDA_FIRST = 1e-3


def _normal_equations(fid_local, ridx, J, e, w, n_frag, n_params, k):
    """N and gradient of the centred weighted problem; centred residuals."""
    G = len(ridx)
    e_t, W_f = centre_in_fragments(fid_local, w, e, n_frag)
    rows = np.repeat(np.arange(G), k)
    cols = (ridx[:, None] * k + np.arange(k)[None, :]).ravel()
    Js = sparse.csr_matrix((J.ravel(), (rows, cols)), shape=(G, n_params))
    Aw = sparse.csr_matrix((w, (fid_local, np.arange(G))), shape=(n_frag, G))
    J_bar = (Aw @ Js).toarray() / np.maximum(W_f, 1e-300)[:, None]
    JtW = Js.T.multiply(w[None, :]).tocsr()
    N = (JtW @ Js).toarray() - (J_bar.T * W_f[None, :]) @ J_bar
    grad = JtW @ e_t
    return N, grad, e_t, W_f


def _huber_weights(z, k):
    a = np.abs(z)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))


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
        P = problem.n_params
        _, fid_local = np.unique(al.g_fid[sel], return_inverse=True)
        n_frag = int(fid_local.max()) + 1 if len(fid_local) else 0
        ridx, e_fun, jac_fun = model(problem)
        w0 = problem.base_weights()
        scale = problem.param_scale()
        delta = np.zeros(P)
        rw = np.ones(len(sel))
        J = None
        big_step = True
        left_out = np.zeros(len(sel), dtype=bool)    # groups left out of some step
        n_damped = 0
        for it in range(30):
            args = param_vectors(delta, ridx, k)
            e = e_fun(*args)
            if big_step or J is None:
                # The model is nearly linear once the step is small: keep the Jacobian then.
                J = jac_fun(*args, e)
            ok = _finite_rows(e, J)
            left_out |= ~ok
            w = np.where(ok, w0 * rw, 0.0)
            e_ok, J_ok = np.where(ok, e, 0.0), np.where(ok[:, None], J, 0.0)
            N, grad, e_t, W_f = _normal_equations(fid_local, ridx, J_ok, e_ok, w, n_frag, P, k)
            Nm = N[np.ix_(mask, mask)]
            if not (np.isfinite(Nm).all() and np.isfinite(grad).all()):
                raise SolverBug("the normal matrix is not finite although every non-finite group was left out")
            # Leverage-adjusted standardised residuals drive the Huber weights.
            lev = np.clip(w / np.maximum(W_f[fid_local], 1e-300), 0.0, 0.999)
            z = e_t * np.sqrt(w0) / np.sqrt(1.0 - lev)
            rw_new = np.where(ok, _huber_weights(z, settings.huber_k), rw)
            step, tries = self._accepted_step(e_fun, ridx, k, delta, mask, Nm, grad[mask], e_ok, w, ok,
                                              fid_local, n_frag)
            n_damped += tries
            delta[mask] += step
            step_scaled = np.max(np.abs(step) * scale[mask], initial=0.0)
            big_step = step_scaled > 1.0
            converged = step_scaled < 0.05 and np.max(np.abs(rw_new - rw), initial=0.0) < 1e-2
            rw = rw_new
            if converged and it > 0:
                break
        return self._final(problem, delta, rw, fid_local, n_frag, ridx, e_fun, jac_fun, left_out, n_damped)

    @staticmethod
    def _accepted_step(e_fun, ridx, k, delta, mask, Nm, g, e, w, ok, fid_local, n_frag):
        """(step on the active parameters, rejected tries): Gauss-Newton first, damped until the cost falls.

        The cost is compared on the groups finite both now and at the trial
        point; a group whose model is not finite at the trial point is left
        out of this comparison, and of the next step (where it is counted).
        A relative 1e-12 of slack allows for rounding at convergence.  No
        acceptable trial: no step.
        """
        lam = 0.0
        for tries in range(MAX_DAMPING_TRIES + 1):
            step = _damped_step(Nm, g, lam)
            if np.isfinite(step).all():
                trial = delta.copy()
                trial[mask] += step
                e_try = e_fun(*param_vectors(trial, ridx, k))
                both = ok & np.isfinite(e_try)
                w_both = np.where(both, w, 0.0)
                cost_now = _weighted_cost(e, w_both, fid_local, n_frag)
                cost_try = _weighted_cost(np.where(both, e_try, 0.0), w_both, fid_local, n_frag)
                if cost_try <= cost_now * (1.0 + 1e-12) + 1e-12:
                    return step, tries
            lam = LAMBDA_FIRST if lam == 0.0 else lam * 10.0
        return np.zeros(int(mask.sum())), MAX_DAMPING_TRIES + 1

    @staticmethod
    def _final(problem, delta, rw, fid_local, n_frag, ridx, e_fun, jac_fun, left_out, n_damped) -> Fit:
        """Normal matrix, residuals, variance factor and Huber cost at the solution."""
        sel, k, mask, hk = problem.sel, problem.k, problem.mask, problem.settings.huber_k
        w0 = problem.base_weights()
        args = param_vectors(delta, ridx, k)
        e = e_fun(*args)
        J = jac_fun(*args, e)
        ok = _finite_rows(e, J)
        left_out |= ~ok
        w = np.where(ok, w0 * rw, 0.0)
        N, _, e_t, _ = _normal_equations(fid_local, ridx, np.where(ok[:, None], J, 0.0), np.where(ok, e, 0.0),
                                         w, n_frag, problem.n_params, k)
        if not np.isfinite(N[np.ix_(mask, mask)]).all():
            raise SolverBug("the final normal matrix is not finite although every non-finite group was left out")
        e_t = np.where(ok, e_t, np.nan)
        dof = max(int(ok.sum()) - n_frag - int(mask.sum()), 1)
        s2 = float(np.nansum(w * e_t * e_t) / dof)
        z = np.abs(e_t[ok]) * np.sqrt(w0[ok])
        cost = float(np.sum(np.where(z <= hk, 0.5 * z * z, hk * z - 0.5 * hk * hk)))
        return Fit(delta, _covariance(N, mask, s2), N, e_t, cost, s2, int(left_out.sum()), n_damped)
