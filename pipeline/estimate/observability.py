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
