"""Normal equations of the robust solve: centred, with per-aircraft nuisances eliminated.

Entry point: :func:`normal_equations`.  Unknowns: theta (P: k per radar, then
the global parameters) and one range offset per aircraft, ``a`` (m, zero-mean
prior of sigma ``sigma_a``).  The fragment line positions ``mu_f`` are
eliminated by weighted centring within each fragment; after it each
aircraft's column touches only its own fragments, so the aircraft block of the
normal matrix is diagonal and the offsets are eliminated by a Schur complement
without an (aircraft x aircraft) matrix:

    N_red = N_tt - N_ta diag(1/N_aa) N_at,   g_red = g_t - N_ta (g_a / N_aa)

Costs are sums of w * e_t^2 (w in 1/m^2), so everything is in units of chi^2.
The standard errors clustered by aircraft (:func:`clustered_covariance`) are
the sandwich ``N_red^-1 (sum_c s_c s_c^T) N_red^-1`` over the aircraft's
score sums ``s_c``: the fragments of one aircraft share its transponder
offset and height errors, and are not independent.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from pipeline.estimate.solve_base import centre_in_fragments


@dataclass
class Aircraft:
    """The per-aircraft nuisance of one fit."""

    index: np.ndarray         # (G,) local aircraft index of each group
    n: int                    # number of aircraft
    inv_prior: float          # 1 / sigma_a^2, 1/m^2 (0: no offsets modelled)


@dataclass
class Normal:
    N: np.ndarray             # (P, P) reduced normal matrix (anchors included)
    grad: np.ndarray          # (P,) reduced half-gradient
    e_t: np.ndarray           # (G,) centred residuals, m
    W_f: np.ndarray           # (F,) fragment weights
    Js: object                # (G, P) sparse Jacobian of theta
    N_ta: np.ndarray | None   # (P, A) theta-aircraft block
    N_aa: np.ndarray | None   # (A,) aircraft diagonal (prior included)
    g_a: np.ndarray | None    # (A,) aircraft half-gradient (prior included)


def jacobian_matrix(ridx, J, Jg, k, n_params):
    """(G, P) sparse: the radar columns of each group's radar, then the dense global columns."""
    G, n_g = len(ridx), Jg.shape[1]
    n_r = n_params - n_g
    cols = np.concatenate([ridx[:, None] * k + np.arange(k)[None, :],
                           np.broadcast_to(n_r + np.arange(n_g), (G, n_g))], axis=1).ravel()
    vals = np.concatenate([J, Jg], axis=1).ravel()
    # k + n_g entries a row, already in row order with the columns ascending
    # (radar columns, then the globals): the CSR arrays directly, the same
    # matrix as through COO without its sort.
    indptr = np.arange(0, G * (k + n_g) + 1, k + n_g)
    return sparse.csr_matrix((vals, cols, indptr), shape=(G, n_params))


def normal_equations(fid_local, ridx, J, Jg, ja, e, w, n_frag, n_params, k, air: Aircraft | None,
                     a_cur=None, anchor=None, delta=None) -> Normal:
    """Reduced normal equations at the current point.

    ``J`` (G, k) radar columns, ``Jg`` (G, n_g) global columns, ``ja`` (G,)
    the aircraft column (that of the range bias), ``e`` residuals, ``w``
    weights; ``a_cur`` (A,) the current aircraft offsets; ``anchor`` (A_info,
    r0) the anchors' quadratic cost on theta with ``delta`` the current increment.
    """
    G = len(ridx)
    e_t, W_f = centre_in_fragments(fid_local, w, e, n_frag)
    Js = jacobian_matrix(ridx, J, Jg, k, n_params)
    Aw = sparse.csr_matrix((w, (fid_local, np.arange(G))), shape=(n_frag, G))
    # The centring term sum_f W_f Jbar_f Jbar_f^T with Jbar_f = S_f / W_f, S = Aw Js, kept
    # sparse: a fragment row of S touches only its own radars' columns (and the globals),
    # where a dense (F, P) Jbar cost O(F P^2) per step on a large network.
    S = (Aw @ Js).tocsr()
    JtW = Js.T.multiply(w[None, :]).tocsr()
    centring = S.T @ sparse.diags(1.0 / np.maximum(W_f, 1e-300)) @ S
    N = (JtW @ Js).toarray() - centring.toarray()
    grad = JtW @ e_t
    if anchor is not None:
        A_info, r0 = anchor
        N = N + A_info
        grad = grad + A_info @ (r0 + delta)
    N_ta = N_aa = g_a = None
    if air is not None and air.inv_prior > 0.0:
        ja_t, _ = centre_in_fragments(fid_local, w, ja, n_frag)
        M = sparse.csr_matrix((w * ja_t, (np.arange(G), air.index)), shape=(G, air.n))
        N_ta = (Js.T @ M).toarray()
        N_aa = np.bincount(air.index, weights=w * ja_t * ja_t, minlength=air.n) + air.inv_prior
        g_a = np.bincount(air.index, weights=w * ja_t * e_t, minlength=air.n) + air.inv_prior * a_cur
        N = N - (N_ta / N_aa[None, :]) @ N_ta.T
        grad = grad - N_ta @ (g_a / N_aa)
    return Normal(N, grad, e_t, W_f, Js, N_ta, N_aa, g_a)


def aircraft_step(ne: Normal, step_full: np.ndarray) -> np.ndarray | None:
    """The aircraft offsets' step that goes with a step of theta (back-substitution)."""
    if ne.N_aa is None:
        return None
    return -(ne.g_a + ne.N_ta.T @ step_full) / ne.N_aa


def sandwich(bread: np.ndarray, scores: np.ndarray, floor_cov: np.ndarray | None = None) -> np.ndarray:
    """Cluster-robust covariance ``bread (S^T S) bread * C/(C-1)`` over the C rows of ``scores``.

    ``scores`` (C, P): each cluster's summed score; ``bread``: the inverse
    normal matrix.  With ``floor_cov`` (e.g. the model's own covariance) no
    variance comes out below its diagonal (the correlations are kept): a
    few clusters that happen to agree do not make an estimate look better
    than its noise allows.
    """
    C = scores.shape[0]
    cov = bread @ (scores.T @ scores) @ bread * (C / max(C - 1, 1))
    if floor_cov is None:
        return cov
    var = np.maximum(np.diag(cov), 1e-300)
    f = np.sqrt(np.maximum(var, np.diag(floor_cov)) / var)
    return cov * f[:, None] * f[None, :]


def clustered_covariance(ne: Normal, w, clusters, n_clusters, mask, anchor_info=None, air=None,
                         a_cur=None) -> np.ndarray:
    """Sandwich covariance of theta, clustered (score sums of groups sharing a cluster).

    The score of a group is ``w e_t J_theta`` (centred residuals, so the
    centring of the Jacobian drops out of the sums over a fragment); with the
    aircraft offsets profiled out, each aircraft's data score is carried
    into theta by ``-N_ta / N_aa`` (``clusters`` must then be the aircraft).  A factor C/(C-1) for few clusters.  Anchors add their
    information to the meat (independent observations).
    """
    P = ne.N.shape[0]
    cov = np.full((P, P), np.nan)
    G = len(w)
    C = sparse.csr_matrix((np.ones(G), (np.arange(G), clusters)), shape=(G, n_clusters))
    S = (ne.Js.T.multiply((w * ne.e_t)[None, :]) @ C)      # (P, C) per-cluster score sums
    S = np.asarray(S.todense()) if sparse.issparse(S) else np.asarray(S)
    if ne.N_aa is not None:
        g_data = ne.g_a - air.inv_prior * a_cur
        S = S - ne.N_ta * (g_data / ne.N_aa)[None, :]
    Sm = S[mask]
    used = np.count_nonzero(np.abs(Sm).sum(axis=0) > 0)
    meat = Sm @ Sm.T * (used / max(used - 1, 1))
    if anchor_info is not None:
        meat = meat + anchor_info[np.ix_(mask, mask)]
    Nm = ne.N[np.ix_(mask, mask)]
    try:
        if np.linalg.cond(Nm) < 1e14:
            Ni = np.linalg.inv(Nm)
            cov[np.ix_(mask, mask)] = Ni @ meat @ Ni
    except np.linalg.LinAlgError:
        pass
    return cov
