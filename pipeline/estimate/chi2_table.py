"""Chi-square quantile ratios ``chi2.ppf(q, dof) / dof`` for the run's fixed quantiles, tabulated.

A run's gates use three quantiles (noise trimming, the straightness test, the
clock stage's group gate) at small integer dof (plots per group, tens).
scipy.special computes them exactly, but importing it costs a run 0.35-0.45
CPU s at start-up, more than everything it is used for.  The ratios for
those quantiles and dof 1..MAX_DOF are therefore kept in ``chi2_ratio.npy``
beside this module, made by scipy (:func:`make`; ``python -m
pipeline.estimate.chi2_table`` writes the file again) and tested equal to
scipy's to the bit.  Any other quantile or dof is computed by scipy as before
(:func:`pipeline.estimate.noise.chi2_ratio`).
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

# The defaults of noise.TRIM_QUANTILE, RunSettings.straightness_p and timing_fit.GROUP_GATE_P
# (a test checks that they are here).
QUANTILES = (0.99, 0.999, 0.9999)
# A fragment window of an hour at 4 s scans: groups of up to ~900 plots.
MAX_DOF = 1024
PATH = Path(__file__).with_name("chi2_ratio.npy")


def make() -> np.ndarray:
    """(len(QUANTILES), MAX_DOF + 1) ratios by scipy; column 0 (dof 0) is unused and 0."""
    from scipy.special import gammaincinv
    dof = np.arange(1, MAX_DOF + 1)
    table = np.zeros((len(QUANTILES), MAX_DOF + 1))
    for i, q in enumerate(QUANTILES):
        # As noise.chi2_ratio computes it: 2 gammaincinv(dof / 2, q) / dof.
        table[i, 1:] = 2.0 * gammaincinv(dof / 2, q) / dof
    return table


@functools.cache
def _stored() -> np.ndarray | None:
    try:
        table = np.load(PATH)
    except OSError:
        return None
    return table if table.shape == (len(QUANTILES), MAX_DOF + 1) else None


def lookup(q: float, dof: np.ndarray) -> np.ndarray | None:
    """The tabulated ratios at integer ``dof`` (any shape) for quantile ``q``; None when not tabulated."""
    if q not in QUANTILES or dof.dtype.kind not in "iu":
        return None
    if dof.size and (dof.min() < 1 or dof.max() > MAX_DOF):
        return None
    table = _stored()
    return None if table is None else table[QUANTILES.index(q)][dof]


if __name__ == "__main__":
    np.save(PATH, make())
    print(f"wrote {PATH}")
