"""The default estimator ("robust"): weighted GLS on the per-radar cross-track coordinates.

Each group's coordinate is weighted by its modelled variance; the nuisance
line position ``mu_f`` is eliminated by weighted centring within the
fragment (equivalent to using all pairs D_ij with their correct covariance,
without counting a radar's noise twice); Huber-reweighted (IRLS) against bad
fragments; Gauss-Newton on the exact model.  Standard errors from the inverse
normal matrix times the residual variance factor.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse

from pipeline.estimate.solve_base import Fit, Problem, centre_in_fragments, model, param_vectors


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
        for it in range(30):
            args = param_vectors(delta, ridx, k)
            e = e_fun(*args)
            if big_step or J is None:
                # The model is nearly linear once the step is small: keep the Jacobian then.
                J = jac_fun(*args, e)
            w = w0 * rw
            N, grad, e_t, W_f = _normal_equations(fid_local, ridx, J, e, w, n_frag, P, k)
            # Leverage-adjusted standardised residuals drive the Huber weights.
            lev = np.clip(w / np.maximum(W_f[fid_local], 1e-300), 0.0, 0.999)
            z = e_t * np.sqrt(w0) / np.sqrt(1.0 - lev)
            rw_new = _huber_weights(z, settings.huber_k)
            Nm = N[np.ix_(mask, mask)]
            try:
                step = -np.linalg.solve(Nm, grad[mask])
            except np.linalg.LinAlgError:
                step = -np.linalg.lstsq(Nm, grad[mask], rcond=None)[0]
            delta[mask] += step
            step_scaled = np.max(np.abs(step) * scale[mask], initial=0.0)
            big_step = step_scaled > 1.0
            converged = step_scaled < 0.05 and np.max(np.abs(rw_new - rw), initial=0.0) < 1e-2
            rw = rw_new
            if converged and it > 0:
                break
        args = param_vectors(delta, ridx, k)
        e = e_fun(*args)
        w = w0 * rw
        N, _, e_t, W_f = _normal_equations(fid_local, ridx, jac_fun(*args, e), e, w, n_frag, P, k)
        dof = max(len(sel) - n_frag - int(mask.sum()), 1)
        s2 = float(np.sum(w * e_t * e_t) / dof)
        z = np.abs(e_t) * np.sqrt(w0)
        hk = settings.huber_k
        cost = float(np.sum(np.where(z <= hk, 0.5 * z * z, hk * z - 0.5 * hk * hk)))
        return Fit(delta, _covariance(N, mask, s2), N, e_t, cost, s2)
