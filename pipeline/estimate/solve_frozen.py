"""The robust rounds' work on the layout's halves: a round on a kept normal matrix, the rounds' weights.

Entry points: :func:`gradient_round` and :func:`current_weights` (each on the
layout's two threads when it has halves, as its builds).  Between two of the fit's full builds
(:meth:`pipeline.estimate.solve_normal.Layout.normal_equations`) with the same
Jacobian, a round's weights differ from the build's on a few groups (the
outlying ones, by a little): the normal matrix (and the aircraft block that
eliminates the offsets) is kept, and only what the residuals move is summed
again: the centred residuals, the gradient and the aircraft's half-gradient.
The fixed point (a zero gradient at the point's own weights) is the one of
full builds; the kept matrix changes only the path to it, by as much as the
weights moved the information (``solve_robust.FROZEN_INFORMATION``).
"""
from __future__ import annotations

import numpy as np

from pipeline.estimate.solve_base import centre_in_fragments
from pipeline.estimate.solve_normal import Layout, Normal


def gradient_round(layout: Layout, kept: Normal, J, Jg, ja, e, w, a_cur=None, anchor=None,
                   delta=None) -> Normal:
    """:meth:`Layout.normal_equations` at residuals ``e`` (m) and weights ``w`` (1/m^2) with the normal
    matrix, the theta-aircraft block and the aircraft diagonal of the build ``kept``.

    The sums run over the layout's halves of the fragments (each centres its own
    fragments); per-aircraft sums of ``w ja e_t`` need no centred aircraft column:
    a fragment's groups share its aircraft, and ``e_t`` sums to zero in a fragment.
    """
    air = layout.air
    e_t = np.empty(len(e))
    sums = on_halves(layout, _half_sums, J, Jg, ja, e, w, e_t)
    grad = sum(s[0] for s in sums)
    g_a = sum(s[1] for s in sums) if air is not None else None
    W_f = [s[2] for s in sums]
    if anchor is not None:
        A_info, r0 = anchor
        grad = grad + A_info @ (r0 + delta)
    if air is not None:
        g_a = g_a + air.inv_prior * a_cur
        grad = grad - np.einsum("pa,a->p", kept.N_ta, g_a / kept.N_aa)
    return Normal(kept.N, grad, e_t, np.concatenate(W_f), (layout.ridx, J, Jg, layout.k, layout.P), kept.N_ta,
                  kept.N_aa, g_a)


def _huber_weights(z, k):
    a = np.abs(z)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))


def robust_weights(e_t, w, W_of_group, sqrt_w0, huber_k):
    """(G,) Huber weights of the centred residuals ``e_t`` (m) under the weights ``w`` (1/m^2).

    Leverage-adjusted standardised residuals drive them: a group's own share of
    its fragment's weight ``W_of_group`` pulls the line position towards it.
    """
    lev = np.clip(w / np.maximum(W_of_group, 1e-300), 0.0, 0.999)
    return _huber_weights(e_t * sqrt_w0 / np.sqrt(1.0 - lev), huber_k)


def on_halves(layout: Layout, fn, *args) -> list:
    """``fn(part, rows, *args)`` of each half of ``layout`` on its threads (numpy releases the GIL in
    its loops), or of the whole layout (rows: all) when it has none."""
    if layout.halves is None:
        return [fn(layout, slice(None), *args)]
    return [f.result() for f in [layout.pool.submit(fn, h, h.rows, *args) for h in layout.halves]]


def current_weights(layout: Layout, e, w, sqrt_w0, huber_k, ok, rw) -> np.ndarray:
    """(G,) the Huber weights of the residuals ``e`` (m) centred under the weights ``w`` (1/m^2), where
    ``ok``; ``rw`` elsewhere (:func:`robust_weights`).  Each group's
    value is computed alone within its fragment: the halves give the same bits as one piece."""
    out = np.empty(len(e))

    def half(part, rows):
        fid, w_p = part.fid, w[rows]
        e_t, W = centre_in_fragments(fid, w_p, e[rows], part.n_frag)
        out[rows] = np.where(ok[rows], robust_weights(e_t, w_p, W[fid], sqrt_w0[rows], huber_k), rw[rows])
    on_halves(layout, half)
    return out


def _half_sums(part: Layout, rows, J, Jg, ja, e, w, e_t):
    """(gradient (P,), aircraft half-gradient or None, fragment weights) of the groups ``rows`` of
    ``part`` (a half, or the whole layout); their centred residuals written into ``e_t[rows]``."""
    k, n_r = part.k, part.n_r
    fid, w_p = part.fid, w[rows]
    et, W = centre_in_fragments(fid, w_p, e[rows], part.n_frag)
    we = w_p * et
    grad = np.zeros(part.P)
    cols = part.ridx * k
    for i in range(k):
        grad[:n_r] += np.bincount(cols + i, weights=J[rows, i] * we, minlength=n_r)
    if Jg.shape[1]:
        # (einsum, not BLAS: a product this small wakes OpenBLAS's threads, which then spin;
        # see solve_normal.BLAS_SERIAL_MNK)
        grad[n_r:] = np.einsum("g,gj->j", we, Jg[rows])
    g_a = None
    if part.air is not None:
        g_a = np.bincount(part.air.index, weights=ja[rows] * we, minlength=part.air.n)
    e_t[rows] = et
    return grad, g_a, W
