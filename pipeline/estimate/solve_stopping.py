"""When a robust fit's rounds stop: bounds of what the weights can still move (:func:`settled`).

Entry point: :func:`settled` (:class:`pipeline.estimate.solve_robust.RobustGLS`
calls it each round with its STOP_STEP and STOP_COVARIANCE, or a provisional
fit's bounds); :func:`information_change` and :func:`moved` are its measures.
"""
from __future__ import annotations

import numpy as np


def settled(step_scaled, last_step, d_rw, w0, w, J, Jg, ne, mask, k, stop_step, stop_covariance) -> bool:
    """The round loop may stop: what the weights still have to change moves the step by less than
    ``stop_step`` tolerances and the covariance by less than ``stop_covariance`` relative.

    With the model linear (the rounds' predictions) a round's step is what the
    previous round's change of the weights moved; the IRLS rounds contract, at
    the rate ``rho`` of two successive steps (taken no faster than 1/2), so
    the steps still to come sum to ``step rho / (1 - rho)`` (``step_scaled``, in
    tolerances).  The pending change ``d_rw`` (G,) of the weights moves each
    parameter's information by at most ``sum |d_rw| w0 x^2 / N_ii`` (the
    groups' uncentred Jacobian columns ``x`` against the centred, reduced
    diagonal: an upper bound of the diagonal's change) and the variance factor
    by ``sum |d_rw| w0 e_t^2 / sum w e_t^2``; their sum, over the same
    geometric tail, bounds the covariance's relative change to the fixed point
    at first order.  Why these bounds: a tenth of the run's tolerances keeps
    the run's own convergence test (increments below the tolerances) from
    seeing the solver's stopping error, and 1e-4 relative is far below the
    covariance's sampling error (~1/sqrt(2 dof) ~ 1e-2 and less for any
    network this fits).
    """
    rho = step_scaled / last_step if last_step > 0 else 1.0
    if not rho < 1.0:
        return step_scaled == 0.0 and not np.any(d_rw)
    rho = max(rho, 0.5)
    tail = rho / (1.0 - rho)
    if step_scaled * tail >= stop_step:
        return False
    changed = np.flatnonzero(d_rw)
    if not len(changed):
        return True
    dw = np.abs(d_rw[changed]) * w0[changed]
    s2_change = float(np.sum(dw * ne.e_t[changed] ** 2) / max(float(np.sum(w * ne.e_t ** 2)), 1e-300))
    return (information_change(changed, dw, J, Jg, ne, mask, k) + s2_change) * tail < stop_covariance


def information_change(changed, dw, J, Jg, ne, mask, k) -> float:
    """The largest relative change of an active parameter's information that weights changed by
    ``dw`` (1/m^2) on the groups ``changed`` can make: their uncentred ``sum dw x^2`` against the
    normal matrix's (centred, reduced) diagonal, an upper bound."""
    cols = np.concatenate([J[changed], Jg[changed]], axis=1)
    info = np.zeros(ne.N.shape[0])
    ridx = ne.jacobian[0][changed]
    n_r = ne.N.shape[0] - Jg.shape[1]
    for i in range(k):
        info[:n_r] += np.bincount(ridx * k + i, weights=dw * cols[:, i] ** 2, minlength=n_r)
    info[n_r:] = dw @ cols[:, k:] ** 2
    diag = np.diag(ne.N)[mask]
    return float(np.max(info[mask] / np.maximum(diag, 1e-300), initial=0.0))


def moved(delta, a, delta_at, a_at, mask, scale, settings) -> float:
    """How far (delta, a) is from (delta_at, a_at), in tolerances (the aircraft offsets' the range's)."""
    d = np.max(np.abs(delta - delta_at)[mask] * scale[mask], initial=0.0)
    if a is not None and a_at is not None and len(a):
        d = max(d, float(np.max(np.abs(a - a_at))) / settings.tol_range_m)
    return float(d)
