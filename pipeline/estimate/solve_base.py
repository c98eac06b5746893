"""The solve role's interface: an estimator fits one increment of the radars' biases.

Model (exact geometry, no small-angle formula): a radar's centroid in a
fragment, corrected by an increment ``delta`` of its biases, moves by
``dP(delta) = P(polar_c corrected by delta) - P(polar_c)`` where ``P`` places a
polar point on WGS84 with its height.  After the correction every radar's
cross-track coordinate ``y_g + <dP_g, n_f>`` (metres) should be the same line
position ``mu_f`` in each fragment.

An estimator is an object with a ``name`` and ``fit(problem) -> Fit``
(:class:`Estimator`); the variants are :mod:`pipeline.estimate.solve_robust`
(weighted GLS, Huber, Gauss-Newton) and :mod:`pipeline.estimate.solve_paper`
(the paper's D^2-weighted functional).  :func:`pipeline.estimate.solve.solve_increment`
calls one and judges observability on its result.

Parameters are laid out radar by radar, ``k`` per radar: azimuth (deg),
range (m) and, with range gain, gain (dimensionless).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline.estimate.model import Biases, Network

AZ_STEP_DEG = 1e-4
RANGE_STEP_M = 0.1
GAIN_STEP = 1e-6


@dataclass
class Problem:
    """The groups one fit uses: the alignment ``al``, its selected groups ``sel``, the active parameters."""

    network: Network
    biases: Biases                # current biases (the increment is solved on top of them)
    al: object                    # pipeline.estimate.align.Alignment
    sel: np.ndarray               # (G,) indices of the groups used
    k: int                        # parameters per radar
    settings: object              # RunSettings
    mask: np.ndarray              # (R*k,) bool: parameters being estimated

    @property
    def n_params(self) -> int:
        return len(self.network) * self.k

    def base_weights(self) -> np.ndarray:
        """1/m^2: inverse modelled variance of each selected group's cross-track coordinate."""
        # The 1 mm floor keeps a zero modelled sigma (noise-free data) from an infinite weight.
        return 1.0 / np.maximum(self.al.g_sigma_y[self.sel], 1e-3) ** 2

    def param_scale(self) -> np.ndarray:
        """(R*k,) 1/tolerance per parameter: a step of 1 in these units is one tolerance."""
        which = np.arange(self.n_params) % self.k
        s = self.settings
        return np.where(which == 0, 1.0 / s.tol_azimuth_deg, np.where(which == 1, 1.0 / s.tol_range_m, 1e6))


@dataclass
class Fit:
    """One estimator's answer for the increment; arrays over all R*k parameters."""

    delta: np.ndarray             # (R*k,) increment, zero where not estimated
    cov: np.ndarray               # (R*k, R*k) covariance, NaN where not estimable
    normal: np.ndarray            # (R*k, R*k) normal matrix (robust) or Hessian (paper): its null space
                                  # tells which radars cannot be separated
    e_t: np.ndarray               # (G,) residuals after the increment, centred within each fragment, m
    cost: float                   # the estimator's own objective at delta
    variance_factor: float        # robust: weighted residual variance per dof; NaN for "paper"
    groups_not_finite: int = 0    # groups left out of some step: the model was not finite there
                                  # (e.g. a corrected slant range below the height difference)
    damped_steps: int = 0         # trial steps rejected (cost not lower, or groups not finite) and damped


class SolverBug(RuntimeError):
    """An internal error of the solver (e.g. a non-finite normal matrix): a bug, not bad input."""


class Estimator(Protocol):
    name: str

    def fit(self, problem: Problem) -> Fit:
        """The increment of the active parameters that minimises this estimator's cost."""


def model(problem: Problem):
    """Functions of the exact model on the selected groups: (ridx, e(d_az, d_r, d_g), jac(..., e0))."""
    network, biases, al, sel, k = problem.network, problem.biases, problem.al, problem.sel, problem.k
    ridx = al.g_radar[sel]
    r_c, az_c, h_c = al.g_polar[sel, 0], al.g_polar[sel, 1], al.g_polar[sel, 2]
    n_ecef = al.normal_ecef()[al.g_fid[sel]]
    y = al.g_y[sel]
    g_b = biases.range_gain[ridx]
    p0 = np.stack(network.frames.polar_to_ecef(ridx, r_c, az_c, h_c), -1)

    def e(d_az, d_r, d_g):
        r_new = (r_c * (1.0 + g_b) - d_r) / (1.0 + g_b + d_g)
        p = np.stack(network.frames.polar_to_ecef(ridx, r_new, az_c - d_az, h_c), -1)
        return y + np.einsum("gi,gi->g", p - p0, n_ecef)

    def jac(d_az, d_r, d_g, e0):
        # Forward differences from the value already computed: the model is
        # smooth, and its second-order term over these steps is below 1e-6 m.
        cols = []
        for step, which in ((AZ_STEP_DEG, 0), (RANGE_STEP_M, 1), (GAIN_STEP, 2))[:k]:
            args = [d_az, d_r, d_g]
            args[which] = args[which] + step
            cols.append((e(*args) - e0) / step)
        return np.stack(cols, -1)      # (G, k)

    return ridx, e, jac


def param_vectors(delta_p, ridx, k):
    """Per group (d_az, d_r, d_g) of its radar from the flat parameter vector."""
    d = delta_p.reshape(-1, k)[ridx]
    return d[:, 0], d[:, 1], (d[:, 2] if k == 3 else np.zeros(len(ridx)))


def centre_in_fragments(fid, w, e, n_frag):
    """(e minus its w-weighted mean within each fragment, the fragments' total weights).

    The weighted mean is the least-squares line position mu_f: subtracting it
    eliminates the nuisance parameter of every fragment.
    """
    W_f = np.bincount(fid, weights=w, minlength=n_frag)
    e_bar = np.bincount(fid, weights=w * e, minlength=n_frag) / np.maximum(W_f, 1e-300)
    return e - e_bar[fid], W_f
