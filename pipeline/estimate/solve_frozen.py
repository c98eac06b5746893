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
    air = layout.air
    e_t = np.empty(len(e))
    if layout.halves is None:
        sums = [_half_sums(layout, slice(None), J, Jg, ja, e, w, e_t)]
    else:
        # The halves on the layout's two threads, as its builds (numpy releases the GIL in its loops).
        sums = [f.result() for f in [layout.pool.submit(_half_sums, h, h.rows, J, Jg, ja, e, w, e_t)
                                     for h in layout.halves]]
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


def _half_sums(part: Layout, rows, J, Jg, ja, e, w, e_t):
    """(gradient (P,), aircraft half-gradient or None, fragment weights) of the groups ``rows`` of
    ``part`` (a half, or the whole layout); their centred residuals written into ``e_t[rows]``."""
    k, n_r = part.k, part.n_r
    fid, w_p = part.fid, w[rows]
    W = np.bincount(fid, weights=w_p, minlength=part.n_frag)
    e_p = e[rows]
    mean = np.bincount(fid, weights=w_p * e_p, minlength=part.n_frag) / np.maximum(W, 1e-300)
    et = e_p - mean[fid]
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
