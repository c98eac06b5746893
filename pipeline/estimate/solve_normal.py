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
    jacobian: tuple           # (ridx, J, Jg, k, P): the Jacobian of theta (sparse as `Js`)
    N_ta: np.ndarray | None   # (P, A) theta-aircraft block
    N_aa: np.ndarray | None   # (A,) aircraft diagonal (prior included)
    g_a: np.ndarray | None    # (A,) aircraft half-gradient (prior included)

    @property
    def Js(self):
        """(G, P) sparse Jacobian of theta (:func:`jacobian_matrix`)."""
        return jacobian_matrix(*self.jacobian)


def jacobian_matrix(ridx, J, Jg, k, n_params):
    """(G, P) sparse: the radar columns of each group's radar, then the dense global columns."""
    from scipy import sparse         # only here: the solve itself sums without sparse products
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


@dataclass
class _Pairs:
    """The pairs of different groups in one fragment (g < h), and the bins of their radar blocks."""

    g: np.ndarray             # (Q,) first group of each pair
    h: np.ndarray             # (Q,) second group
    bins: np.ndarray          # (k*k*Q,) flat (P x P) index of J_g[i] J_h[j] in the radar block, (i, j) major
    diag_bins: np.ndarray     # (k*k*G,) flat index of J_g[i] J_g[j] in the group's own radar block
    radar_cols: np.ndarray    # (k*G,) flat index of J_g[i] in theta, i major
    f: np.ndarray             # (Q,) fragment of each pair
    products: tuple = ()      # (J, its columns, (k*k, G) J_g[i] J_g[j], (k*k, Q) J_g[i] J_h[j]) for the last J


_PAIRS_MEMO: list = []


def release() -> None:
    """Drop the kept pairs and products (tens of MB on a day's groups) once a solve is done."""
    _PAIRS_MEMO.clear()


def _pairs(fid_local, ridx, n_frag, k, n_params) -> _Pairs:
    """The fragments' pairs of groups, made once per selection (a solve's iterations share it)."""
    key = (id(fid_local), id(ridx), len(fid_local), n_frag, k, n_params)
    kept = _PAIRS_MEMO[0] if _PAIRS_MEMO else None      # one read: other threads may replace it
    if kept is not None and kept[0] == key:
        return kept[2]
    order = np.argsort(fid_local, kind="stable")
    counts = np.bincount(fid_local, minlength=n_frag)
    starts = np.cumsum(counts) - counts
    # Each group of a fragment with every later one: for the group at position j of
    # its fragment (sorted), partners at positions j+1 .. count-1.
    f_sorted = fid_local[order]
    pos = np.arange(len(order)) - starts[f_sorted]
    n_later = counts[f_sorted] - pos - 1
    g = np.repeat(order, n_later)
    first = np.repeat(np.arange(len(order)) + 1, n_later)
    offset = np.arange(len(g)) - np.repeat(np.cumsum(n_later) - n_later, n_later)
    h = order[first + offset]
    kk = np.arange(k)[:, None]
    col_g, col_h, col_d = ridx[g] * k + kk, ridx[h] * k + kk, ridx * k + kk      # (k, Q), (k, Q), (k, G)
    bins = (col_g[:, None, :] * n_params + col_h[None, :, :]).ravel()
    diag_bins = (col_d[:, None, :] * n_params + col_d[None, :, :]).ravel()
    value = _Pairs(g, h, bins, diag_bins, col_d.ravel(), fid_local[g])
    # The entry holds the arrays of its key, so that their ids are not reused while it is kept.
    _PAIRS_MEMO[:] = [(key, (fid_local, ridx), value)]
    return value


def _products(pairs: _Pairs, J, k):
    """(J's columns, (k*k, G) products J_g[i] J_g[j], (k*k, Q) products J_g[i] J_h[j] of the pairs).

    Kept for the last J (a solve's steps on its linear prediction keep the
    Jacobian; only the weights change): compared by value, which costs one pass.
    """
    kept = pairs.products                 # a tuple, replaced whole: safe to read while another thread does
    if kept and kept[0].shape == J.shape and np.array_equal(kept[0], J):
        return kept[1], kept[2], kept[3]
    Jc = [np.ascontiguousarray(J[:, i]) for i in range(k)]
    Jg, Jh = [c[pairs.g] for c in Jc], [c[pairs.h] for c in Jc]
    # Column by column (k^2 products of (Q,) arrays): numpy's broadcasting over
    # (Q, k, k) with k = 2 costs several times more.
    own = np.stack([a * b for a in Jc for b in Jc])
    cross = np.stack([a * b for a in Jg for b in Jh])
    pairs.products = (J.copy(), Jc, own, cross)
    return Jc, own, cross


def normal_equations(fid_local, ridx, J, Jg, ja, e, w, n_frag, n_params, k, air: Aircraft | None,
                     a_cur=None, anchor=None, delta=None) -> Normal:
    """Reduced normal equations at the current point.

    ``J`` (G, k) radar columns, ``Jg`` (G, n_g) global columns, ``ja`` (G,)
    the aircraft column (that of the range bias), ``e`` residuals, ``w``
    weights; ``a_cur`` (A,) the current aircraft offsets; ``anchor`` (A_info,
    r0) the anchors' quadratic cost on theta with ``delta`` the current increment.

    With ``x_g`` a group's Jacobian row and ``x~_g`` the same centred in its
    fragment, ``N = sum_g w_g x_g x~_g^T``.  Its radar-radar blocks need the
    centring's cross terms of different groups of a fragment
    (``-w_g w_h / W_f J_g J_h^T``, over the fragment's pairs, :func:`_pairs`);
    every block with a global column takes the centred global columns group
    by group.  Sums by ``bincount`` over the blocks' entries (no sparse products).
    """
    G, P, n_g = len(ridx), n_params, Jg.shape[1]
    n_r = P - n_g
    e_t, W_f = centre_in_fragments(fid_local, w, e, n_frag)
    inv_W = 1.0 / np.maximum(W_f, 1e-300)
    pairs = _pairs(fid_local, ridx, n_frag, k, P)
    own = w - w * w * inv_W[fid_local]           # w_g - w_g^2 / W_f: the group with itself
    cross = -(w[pairs.g] * w[pairs.h]) * inv_W[pairs.f]
    Jc, own_prod, cross_prod = _products(pairs, J, k)
    own_rr = np.bincount(pairs.diag_bins, weights=(own_prod * own).ravel(), minlength=P * P).reshape(P, P)
    # The pairs summed one way (g before h): their transposes are the other half.
    cross_rr = np.bincount(pairs.bins, weights=(cross_prod * cross).ravel(), minlength=P * P).reshape(P, P)
    N = own_rr + cross_rr + cross_rr.T
    we = w * e_t
    grad = np.zeros(P)
    grad[:n_r] = np.bincount(pairs.radar_cols, weights=np.concatenate([we * c for c in Jc]), minlength=n_r)
    if n_g:
        # Contiguous (n_g, G) rows: a matrix product of strided columns misses BLAS.
        Jg_rows = np.ascontiguousarray(Jg.T)
        wJg_t = (Jg_rows - _fragment_means(fid_local, w, Jg_rows, inv_W)) * w
        rg = np.stack([np.bincount(pairs.radar_cols, weights=np.concatenate([c * wJg_t[j] for c in Jc]),
                                   minlength=n_r) for j in range(n_g)], -1)
        N[:n_r, n_r:] = rg
        N[n_r:, :n_r] = rg.T
        N[n_r:, n_r:] = Jg_rows @ wJg_t.T
        grad[n_r:] = Jg_rows @ we
    if anchor is not None:
        A_info, r0 = anchor
        N = N + A_info
        grad = grad + A_info @ (r0 + delta)
    N_ta = N_aa = g_a = None
    if air is not None and air.inv_prior > 0.0:
        ja_t, _ = centre_in_fragments(fid_local, w, ja, n_frag)
        wa = w * ja_t
        N_ta = np.zeros((P, air.n))
        N_ta[:n_r] = np.bincount(pairs.radar_cols * air.n + np.tile(air.index, k),
                                 weights=np.concatenate([c * wa for c in Jc]),
                                 minlength=n_r * air.n).reshape(n_r, air.n)
        for j in range(n_g):
            N_ta[n_r + j] = np.bincount(air.index, weights=Jg_rows[j] * wa, minlength=air.n)
        N_aa = np.bincount(air.index, weights=wa * ja_t, minlength=air.n) + air.inv_prior
        g_a = np.bincount(air.index, weights=wa * e_t, minlength=air.n) + air.inv_prior * a_cur
        N = N - (N_ta / N_aa[None, :]) @ N_ta.T
        grad = grad - N_ta @ (g_a / N_aa)
    return Normal(N, grad, e_t, W_f, (ridx, J, Jg, k, P), N_ta, N_aa, g_a)


def _fragment_means(fid_local, w, rows, inv_W):
    """(n, G) each group's fragment's w-weighted mean of the rows of ``rows`` (n, G)."""
    n_frag = len(inv_W)
    return np.stack([(np.bincount(fid_local, weights=w * x, minlength=n_frag) * inv_W)[fid_local] for x in rows])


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
    information to the meat (independent observations), and so does the
    offsets' prior: the share of each offset's variance that the residuals
    cannot show (benchmarks/crb.py measures what it restores).
    """
    P = ne.N.shape[0]
    cov = np.full((P, P), np.nan)
    ridx, J, Jg, k, _ = ne.jacobian
    we = w * ne.e_t
    n_r = P - Jg.shape[1]
    # (P, C) per-cluster score sums: each group's radar columns, then its global columns.
    S = np.empty((P, n_clusters))
    S[:n_r] = np.bincount(((ridx * k)[None, :] + np.arange(k)[:, None]).ravel() * n_clusters + np.tile(clusters, k),
                          weights=(J.T * we).ravel(), minlength=n_r * n_clusters).reshape(n_r, n_clusters)
    for j in range(Jg.shape[1]):
        S[n_r + j] = np.bincount(clusters, weights=Jg[:, j] * we, minlength=n_clusters)
    if ne.N_aa is not None:
        g_data = ne.g_a - air.inv_prior * a_cur
        S = S - ne.N_ta * (g_data / ne.N_aa)[None, :]
    Sm = S[mask]
    used = np.count_nonzero(np.abs(Sm).sum(axis=0) > 0)
    meat = Sm @ Sm.T * (used / max(used - 1, 1))
    if ne.N_aa is not None:
        # The residuals cannot show the offsets' common part (the fit absorbs
        # it): of aircraft c's offset a_c ~ N(0, 1/ip), theta's error carries
        # N_ta,c (ip / N_aa,c) a_c, whose variance is added here as the
        # anchors' is (N_aa with the prior; the range biases' common mode is
        # known only through it).
        ip = air.inv_prior
        f = ip * (ne.N_aa - ip) / ne.N_aa ** 3
        meat = meat + ((ne.N_ta * f[None, :]) @ ne.N_ta.T)[np.ix_(mask, mask)]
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
