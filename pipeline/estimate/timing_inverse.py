"""Inverses of stacks of small symmetric positive definite matrices, for the clock fit.

Entry point: :func:`stacked_inverse` (:mod:`pipeline.estimate.timing_fit`
inverts one (K+1, K+1) Schur complement per fragment with it).
"""
from __future__ import annotations

import numpy as np


def stacked_inverse(H):
    """Inverses of a stack (F, k, k) of small symmetric positive definite matrices; NaN where one is not.

    For k <= 3 (degrees 1 and 2) by cofactors, else Gauss-Jordan on the
    whole stack at once (k steps of array operations, no pivoting: a positive
    definite matrix needs none): for the few unknowns of a fragment either is
    many times faster than a LAPACK call per matrix.  A matrix whose leading
    principal minors are not all positive (a degenerate fragment; exactly
    where Gauss-Jordan meets a non-positive pivot) gives NaN.
    """
    F, k, _ = H.shape
    if k <= 3:
        return _inverse_cofactors(H)
    aug = np.concatenate([H, np.broadcast_to(np.eye(k), (F, k, k))], axis=2)
    bad = np.zeros(F, bool)
    for i in range(k):
        piv = aug[:, i, i].copy()
        bad |= ~(piv > 0)
        row = aug[:, i, :] / np.where(bad, 1.0, piv)[:, None]
        aug -= aug[:, :, i, None] * row[:, None, :]
        aug[:, i, :] = row
    out = aug[:, :, k:]
    out[bad] = np.nan
    return out


def _inverse_cofactors(H):
    """:func:`stacked_inverse` of a stack of symmetric 1x1, 2x2 or 3x3 matrices (upper triangle read)."""
    F, k, _ = H.shape
    out = np.empty((F, k, k))
    a = H[:, 0, 0]
    if k == 1:
        det, minors = a, (a,)
        out[:, 0, 0] = 1.0
    elif k == 2:
        b, c = H[:, 0, 1], H[:, 1, 1]
        det = a * c - b * b
        minors = (a, det)
        out[:, 0, 0], out[:, 1, 1] = c, a
        out[:, 0, 1] = out[:, 1, 0] = -b
    else:
        b, c, d, e, f = H[:, 0, 1], H[:, 0, 2], H[:, 1, 1], H[:, 1, 2], H[:, 2, 2]
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        det = a * c00 + b * c01 + c * c02
        minors = (a, a * d - b * b, det)
        out[:, 0, 0], out[:, 1, 1], out[:, 2, 2] = c00, a * f - c * c, a * d - b * b
        out[:, 0, 1] = out[:, 1, 0] = c01
        out[:, 0, 2] = out[:, 2, 0] = c02
        out[:, 1, 2] = out[:, 2, 1] = b * c - a * e
    bad = np.zeros(F, bool)
    for m in minors:
        bad |= ~(m > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out /= np.where(bad, np.nan, det)[:, None, None]
    return out
