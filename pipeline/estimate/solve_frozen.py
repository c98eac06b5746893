"""A robust round on a kept normal matrix: the gradient alone at the round's point and weights.

Entry point: :func:`gradient_round`.  Between two of the fit's full builds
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

from pipeline.estimate.solve_normal import Layout, Normal


def gradient_round(layout: Layout, kept: Normal, J, Jg, ja, e, w, a_cur=None, anchor=None,
                   delta=None) -> Normal:
    """:meth:`Layout.normal_equations` at residuals ``e`` (m) and weights ``w`` (1/m^2) with the normal
    matrix, the theta-aircraft block and the aircraft diagonal of the build ``kept``.

    The sums run over the layout's halves of the fragments (each centres its own
    fragments); per-aircraft sums of ``w ja e_t`` need no centred aircraft column:
    a fragment's groups share its aircraft, and ``e_t`` sums to zero in a fragment.
    """
    k, n_r, P = layout.k, layout.n_r, layout.P
    parts = layout.halves if layout.halves is not None else [layout]
    air = layout.air
    grad = np.zeros(P)
    g_a = np.zeros(air.n) if air is not None else None
    e_t = np.empty(len(e))
    W_f = []
    for part in parts:
        rows = part.rows if layout.halves is not None else slice(None)
        fid, w_p = part.fid, w[rows]
        W = np.bincount(fid, weights=w_p, minlength=part.n_frag)
        e_p = e[rows]
        mean = np.bincount(fid, weights=w_p * e_p, minlength=part.n_frag) / np.maximum(W, 1e-300)
        et = e_p - mean[fid]
        we = w_p * et
        cols = part.ridx * k
        for i in range(k):
            grad[:n_r] += np.bincount(cols + i, weights=J[rows, i] * we, minlength=n_r)
        if Jg.shape[1]:
            grad[n_r:] += we @ Jg[rows]
        if air is not None:
            g_a += np.bincount(part.air.index, weights=ja[rows] * we, minlength=air.n)
        e_t[rows] = et
        W_f.append(W)
    if anchor is not None:
        A_info, r0 = anchor
        grad = grad + A_info @ (r0 + delta)
    if air is not None:
        g_a = g_a + air.inv_prior * a_cur
        grad = grad - kept.N_ta @ (g_a / kept.N_aa)
    return Normal(kept.N, grad, e_t, np.concatenate(W_f), (layout.ridx, J, Jg, k, P), kept.N_ta, kept.N_aa, g_a)
