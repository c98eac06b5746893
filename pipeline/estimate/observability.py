"""Observability: which radars' biases the fragments can estimate (method stage 3).

Each verdict is one named step of the loop in
:func:`pipeline.estimate.solve.solve_increment`; each returns the radars it
rules out, ``{radar index: reason}``, and the loop solves again without them:

* :func:`judge_overlap` (before solving): fewer usable fragments than
  ``min_fragments_per_radar``; the worst radar first, as leaving it out takes
  fragments from its partners;
* :func:`judge_separable`: radars in the (near-)null space of the normal
  matrix, whose biases the geometry cannot separate;
* :func:`judge_geometry` (once, at convergence): standard errors above
  ``max_sigma_azimuth_deg`` / ``max_sigma_range_m``.

How well they can be estimated at best: :func:`line_information` (the
Fisher information the groups' cross-track coordinates carry, the lines and
aircraft offsets profiled out) and :func:`bound_covariance` (its inverse,
the Cramér-Rao bound; ``benchmarks/crb.py`` holds the runs against it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_OVERLAP = "too little overlap"
NOT_SEPARABLE = "too little variety of geometry: its biases cannot be separated"


@dataclass
class UsableGroups:
    """The (fragment, radar) groups a solve uses, and what each radar has of them."""

    sel: np.ndarray             # indices into the alignment's groups
    n_fragments: np.ndarray     # (R,) usable fragments per radar


def usable_groups(al, active: np.ndarray) -> UsableGroups:
    """Used groups of active radars, in fragments that still have two active radars."""
    R = len(active)
    sel = np.flatnonzero(al.g_used & active[al.g_radar])
    cnt = np.bincount(al.g_fid[sel], minlength=al.n_fragments)
    sel = sel[cnt[al.g_fid[sel]] >= 2]
    return UsableGroups(sel, np.bincount(al.g_radar[sel], minlength=R))


def judge_overlap(groups: UsableGroups, active: np.ndarray, settings, anchored=()) -> dict[int, str]:
    """The active radar with the fewest usable fragments, if below the minimum.

    Radars in ``anchored`` (with a bias anchor, which determines them alone) are not ruled out.
    """
    n_frag = groups.n_fragments
    few = active & (n_frag < settings.min_fragments_per_radar)
    few[list(anchored)] = False
    if not few.any():
        return {}
    worst = int(np.argmin(np.where(few, n_frag, np.iinfo(np.int64).max)))
    return {worst: f"{NO_OVERLAP}: {n_frag[worst]} usable fragments (< {settings.min_fragments_per_radar})"}


def judge_separable(sigma: np.ndarray, normal: np.ndarray, mask: np.ndarray, active: np.ndarray,
                    k: int) -> dict[int, str]:
    """Radars of the normal matrix's null space, when some active radar's sigma is not finite.

    ``sigma``: (R, k) standard errors; ``normal``: (R*k, R*k) normal matrix
    (or the paper estimator's Hessian); ``mask``: its active parameters.
    """
    if not (active & ~np.isfinite(sigma).all(axis=1)).any():
        return {}
    return {r: NOT_SEPARABLE for r in null_space_radars(normal, mask, len(active), k)}


def judge_geometry(sigma: np.ndarray, active: np.ndarray, settings) -> dict[int, str]:
    """Active radars whose azimuth or range standard error exceeds its limit."""
    bad = active & ((sigma[:, 0] > settings.max_sigma_azimuth_deg) | (sigma[:, 1] > settings.max_sigma_range_m))
    return {int(r): (f"too little variety of geometry: standard errors {sigma[r, 0]:.3g} deg, "
                     f"{sigma[r, 1]:.3g} m exceed the limits ({settings.max_sigma_azimuth_deg} deg, "
                     f"{settings.max_sigma_range_m} m)") for r in np.flatnonzero(bad)}


def null_space_radars(N, mask, R, k) -> list[int]:
    """Radars with a share of a (near-)null direction of the normal matrix."""
    idx = np.flatnonzero(mask)
    Nm = N[np.ix_(mask, mask)]
    if not np.isfinite(Nm).all():
        return sorted({int(i // k) for i in idx})
    w, v = np.linalg.eigh(Nm)
    null = w <= max(w.max(), 1e-300) * 1e-12
    if not null.any():
        null = w == w.min()
    share = (v[:, null] ** 2).sum(axis=1)
    per_radar = np.zeros(R)
    np.add.at(per_radar, idx // k, share)
    return [int(r) for r in np.flatnonzero(per_radar >= 0.1 * per_radar.max())]


def line_information(fid, J, w, *, along_m=None, heading_info=None, ja=None, air_index=None, n_air=0,
                     air_inv_prior=0.0) -> np.ndarray:
    """(P, P) Fisher information on theta of the groups' cross-track coordinates, nuisances profiled out.

    Model: group g of fragment ``fid[g]`` has cross-track coordinate (m)
    ``y_g = mu_f [+ phi_f along_m[g]] + J[g] theta [+ ja[g] a_c] + noise``,
    noise Gaussian of variance ``1/w[g]`` (``w`` 1/m^2), independent between
    groups.  Nuisances eliminated by Schur complements: each fragment's line
    position ``mu_f`` (m) and, with ``along_m`` (m along the line), its
    heading ``phi_f`` (rad), about which the plots' spread along their groups
    adds ``heading_info`` (F,) 1/rad^2 on its own; with ``ja`` (G,) and
    ``air_index`` (G,) each aircraft's range offset ``a_c`` (m) with a
    zero-mean prior of information ``air_inv_prior`` (1/m^2; 0: no offsets).
    ``J``: (G, P) columns of theta (units of theta's parameters).  Without
    ``along_m`` and with the solve's weights it is the solve's own reduced
    normal matrix (:func:`pipeline.estimate.solve_normal.normal_equations`).
    """
    fid = np.asarray(fid, dtype=np.int64)
    J = np.asarray(J, dtype=float)
    w = np.asarray(w, dtype=float)
    G, P = J.shape
    n_frag = int(fid.max()) + 1 if G else 0
    with_air = ja is not None and air_inv_prior > 0.0 and n_air > 0
    U = np.concatenate([J, np.asarray(ja, dtype=float)[:, None]], axis=1) if with_air else J
    X = np.ones((G, 1)) if along_m is None else np.stack([np.ones(G), np.asarray(along_m, dtype=float)], -1)
    m = X.shape[1]
    # Per fragment: A = sum w x x^T (+ the heading's own information), B = sum w x U^T.
    A = np.zeros((n_frag, m, m))
    np.add.at(A, fid, w[:, None, None] * X[:, :, None] * X[:, None, :])
    if along_m is not None and heading_info is not None:
        A[:, 1, 1] += np.asarray(heading_info, dtype=float)
    B = np.zeros((n_frag, m, U.shape[1]))
    np.add.at(B, fid, w[:, None, None] * X[:, :, None] * U[:, None, :])
    AinvB = np.einsum("fij,fjp->fip", np.linalg.pinv(A), B)
    full = (U * w[:, None]).T @ U - np.einsum("fip,fiq->pq", B, AinvB)
    if not with_air:
        return full
    # Each aircraft's column touches only its own fragments: its block is diagonal.
    f_air = np.zeros(n_frag, dtype=np.int64)
    f_air[fid] = np.asarray(air_index, dtype=np.int64)
    per_frag = np.einsum("fip,fi->fp", B, AinvB[:, :, P])           # (F, P+1): B^T A^-1 b_a
    own = np.bincount(fid, weights=w * U[:, P] * U[:, P], minlength=n_frag) - per_frag[:, P]
    N_aa = np.bincount(f_air, weights=own, minlength=n_air) + air_inv_prior
    cross = np.zeros((n_frag, P))
    np.add.at(cross, fid, (w * U[:, P])[:, None] * U[:, :P])
    cross -= per_frag[:, :P]
    N_ta = np.zeros((P, n_air))
    np.add.at(N_ta.T, f_air, cross)
    return full[:P, :P] - (N_ta / N_aa[None, :]) @ N_ta.T


def bound_covariance(info: np.ndarray, mask: np.ndarray, prior_info: np.ndarray | None = None) -> np.ndarray:
    """(P, P) the Cramér-Rao bound: inverse of the information (plus priors) on the ``mask`` parameters.

    Its radar block is the inverse of the radar information with the other
    masked parameters eliminated (their Schur complement); NaN off the mask
    or where the information is singular.
    """
    P = info.shape[0]
    total = info if prior_info is None else info + prior_info
    out = np.full((P, P), np.nan)
    M = total[np.ix_(mask, mask)]
    if np.isfinite(M).all() and np.linalg.cond(M) < 1e14:
        out[np.ix_(mask, mask)] = np.linalg.inv(M)
    return out
