"""REFERENCE ONLY (tests): main's clock fit before the flat Schur-complement rewrite of
:mod:`pipeline.estimate.timing_fit` (batches of fragments of one width, each batch iterated
until all its fragments converge at the same iteration), kept so that
tests/estimate/test_clock_fast.py compares the library against the previous computation.
The unchanged pieces (constants, FragmentOffsets, _inputs) are the library's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.estimate.timing_fit import (_BINOMIAL, DEGREE, GATE_ROUNDS, GN_ITERATIONS, GN_TOLERANCE_S,
                                          GROUP_GATE_P, MAX_DEGREE, MIN_SPEED_MPS, FragmentOffsets, _inputs)


def _shifted(raw: np.ndarray, d: np.ndarray, order: int) -> np.ndarray:
    """Power sums about a shifted origin: sum (u - d)^n = sum_j C(n, j) (-d)^(n-j) sum u^j, n <= order."""
    out = np.zeros(raw.shape[:-1] + (order + 1,))
    neg = np.where(np.arange(order + 1) % 2 == 1, -1.0, 1.0) * (d[..., None] ** np.arange(order + 1))
    for n in range(order + 1):
        # neg[..., n - j] for j = 0..n, as a reversed view rather than a gathered copy.
        out[..., n] = np.sum(_BINOMIAL[n, :n + 1] * neg[..., n::-1] * raw[..., :n + 1], axis=-1)
    return out


def _inverse(H):
    """Inverses of a stack of normal matrices; a singular one (a degenerate fragment) gives NaN."""
    try:
        return np.linalg.inv(H)
    except np.linalg.LinAlgError:
        out = np.full(H.shape, np.nan)
        for i in range(len(H)):              # rare: find the singular fragments one by one
            try:
                out[i] = np.linalg.inv(H[i])
            except np.linalg.LinAlgError:
                pass
        return out


@dataclass
class _Trajectory:
    """The Gauss-Newton iterates of a batch of fragments of m groups, kept for the next gate round.

    ``p`` (F, I+1, K+1), ``d`` (F, I+1, m): the iterates (index 0 the linear
    start); ``Hi`` (F, I, n, n) the inverse normal matrix and ``conv`` (F, I)
    whether the step made there was below the tolerance; ``done`` (F,) the
    iterations made; ``ok`` (F,) from the start (fast enough to time).  I = GN_ITERATIONS.
    """
    rows: np.ndarray              # (F, m) the groups (moment rows) of each fragment
    p: np.ndarray
    d: np.ndarray
    Hi: np.ndarray
    conv: np.ndarray
    done: np.ndarray
    ok: np.ndarray

    @classmethod
    def empty(cls, rows, K):
        F, m = rows.shape
        n, it = K + m, GN_ITERATIONS
        return cls(rows, np.full((F, it + 1, K + 1), np.nan), np.full((F, it + 1, m), np.nan),
                   np.full((F, it, n, n), np.nan), np.zeros((F, it), bool), np.full(F, -1),
                   np.zeros(F, bool))

    def take(self, prior: "_Trajectory | None") -> None:
        """Copy the iterates of the fragments ``prior`` holds with the same groups."""
        if prior is None or not len(prior.rows) or not len(self.rows):
            return
        pos = np.clip(np.searchsorted(prior.rows[:, 0], self.rows[:, 0]), 0, len(prior.rows) - 1)
        same = np.all(prior.rows[pos] == self.rows, axis=1)
        mine, theirs = np.flatnonzero(same), pos[same]
        for name in ("p", "d", "Hi", "conv", "done", "ok"):
            getattr(self, name)[mine] = getattr(prior, name)[theirs]


def _start(Mt, St, w, K):
    """The linear start of fragments: (p (F, K+1), d (F, m), ok (F,))."""
    F, m = w.shape
    jk = np.add.outer(np.arange(K + 1), np.arange(K + 1))
    # Start: per-radar intercepts with shared higher terms (linear, d = 0).
    n0 = m + K
    H = np.zeros((F, n0, n0))
    g = np.zeros((F, n0))
    r = np.arange(m)
    H[:, r, r] = w * Mt[:, :, 0]
    H[:, :m, m:] = w[:, :, None] * Mt[:, :, 1:K + 1]
    H[:, m:, :m] = np.swapaxes(H[:, :m, m:], 1, 2)
    H[:, m:, m:] = np.einsum("fr,frjk->fjk", w, Mt[:, :, jk[1:, 1:]])
    g[:, :m] = w * St[:, :, 0]
    g[:, m:] = np.einsum("fr,frk->fk", w, St[:, :, 1:])
    x = np.einsum("fij,fj->fi", _inverse(H), g)
    speed = x[:, m]
    ok = np.abs(speed) > MIN_SPEED_MPS
    speed = np.where(ok, speed, 1.0)
    d = -(x[:, :m] - x[:, :1]) / speed[:, None]
    p = np.concatenate([x[:, :1], x[:, m:]], axis=1)           # (F, K+1)
    return p, d, ok


def _solve_batch(Mt, St, SS, w, K, rows, prior=None):
    """Joint fit of F fragments of m groups each.

    ``Mt`` (F, m, 2K+1) and ``St`` (F, m, K+1) are power sums about the
    fragment's centre time, ``SS`` (F, m), ``w`` (F, m) inverse per-plot
    variances; ``rows`` (F, m) the groups' moment rows.  Returns d (F, m)
    with d[:, 0] = 0, its covariance (F, m, m) from the normal equations,
    per-group chi-square (F, m), ok (F,), the speed (m/s) and the iterates
    (:class:`_Trajectory`).  ``prior``: the iterates of an earlier gate
    round; its fragments with the same groups are not iterated again.

    The batch iterates until the step of every fragment (that can be timed)
    is below the tolerance at the same iteration; each fragment's iterates
    depend on its own data only, so a fragment kept from ``prior`` gives
    what iterating it again would.
    """
    F, m = w.shape
    jk = np.add.outer(np.arange(K + 1), np.arange(K + 1))
    tr = _Trajectory.empty(rows, K)
    tr.take(prior)
    new = np.flatnonzero(tr.done < 0)
    if new.size:
        p0, d0, tr.ok[new] = _start(Mt[new], St[new], w[new], K)
        tr.p[new, 0], tr.d[new, 0], tr.done[new] = p0, d0, 0
    ok = tr.ok
    last = GN_ITERATIONS
    for it in range(GN_ITERATIONS):
        # A fragment too slow to time (not ok) is not iterated: its results are not used.
        a = np.flatnonzero(ok & (tr.done <= it))
        if a.size:
            Hi_a, step = _gn_step(Mt[a], St[a], w[a], tr.d[a, it], tr.p[a, it], K)
            tr.Hi[a, it] = Hi_a
            tr.p[a, it + 1] = tr.p[a, it] + step[:, :K + 1]
            d_next = tr.d[a, it].copy()
            d_next[:, 1:] += step[:, K + 1:]
            tr.d[a, it + 1] = d_next
            tr.conv[a, it] = np.all(np.abs(step[:, K + 1:]) < GN_TOLERANCE_S, axis=1)
            tr.done[a] = it + 1
        if np.all(tr.conv[ok, it]):
            last = it + 1
            break
    p, d, Hi = tr.p[:, last], tr.d[:, last], tr.Hi[:, last - 1]
    Mu = _shifted(Mt, d, 2 * K)
    Su = _shifted_s(St, Mt, d, K)
    chi2 = w * (SS - 2.0 * np.einsum("fk,frk->fr", p, Su) + np.einsum("fj,fk,frjk->fr", p, p, Mu[:, :, jk]))
    cov = np.zeros((F, m, m))
    cov[:, 1:, 1:] = Hi[:, K + 1:, K + 1:]
    return d, cov, np.maximum(chi2, 0.0), ok, p[:, 1], tr


def _gn_step(Mt, St, w, d, p, K):
    """One Gauss-Newton step of fragments at (p, d): the inverse normal matrix (F, n, n) and the step (F, n).

    Unknowns: the K+1 coefficients of the motion, then the offsets of groups 1..m-1.
    """
    F, m = w.shape
    n = K + m
    jk = np.add.outer(np.arange(K + 1), np.arange(K + 1))
    kk = np.arange(1, K + 1)
    jd = np.add.outer(np.arange(K + 1), kk - 1)                 # (K+1, K): j + k - 1
    dd = np.add.outer(kk - 1, kk - 1)
    Mu = _shifted(Mt, d, 2 * K)
    Su = _shifted_s(St, Mt, d, K)
    dp = p[:, 1:] * kk                                          # P'(u) coefficients of u^(k-1)
    H = np.zeros((F, n, n))
    g = np.zeros((F, n))
    H[:, :K + 1, :K + 1] = np.einsum("fr,frjk->fjk", w, Mu[:, :, jk])
    h_pd = -w[:, :, None] * np.einsum("fk,frjk->frj", dp, Mu[:, :, jd])     # (F, m, K+1)
    H[:, :K + 1, K + 1:] = np.swapaxes(h_pd[:, 1:], 1, 2)
    H[:, K + 1:, :K + 1] = h_pd[:, 1:]
    h_dd = w * np.einsum("fa,fb,frab->fr", dp, dp, Mu[:, :, dd])
    H[:, np.arange(K + 1, n), np.arange(K + 1, n)] = h_dd[:, 1:]
    pred = np.einsum("fk,frjk->frj", p, Mu[:, :, jk])                      # sum P(u) u^j
    g[:, :K + 1] = np.einsum("fr,frj->fj", w, Su - pred)
    sp = np.einsum("fa,fra->fr", dp, Su[:, :, :K])
    pp = np.einsum("fa,fk,frak->fr", dp, p, Mu[:, :, np.add.outer(kk - 1, np.arange(K + 1))])
    g[:, K + 1:] = (-w * (sp - pp))[:, 1:]
    Hi = _inverse(H)
    return Hi, np.einsum("fij,fj->fi", Hi, g)


def _shifted_s(St, Mt, d, K):
    """sum s (u - d)^k, k <= K, from sum s u^j (binomial), for each group."""
    out = np.zeros(St.shape)
    sign = np.where(np.arange(K + 1) % 2 == 1, -1.0, 1.0) * (d[..., None] ** np.arange(K + 1))
    for k in range(K + 1):
        out[..., k] = np.sum(_BINOMIAL[k, :k + 1] * sign[..., k::-1] * St[..., :k + 1], axis=-1)
    return out


def _fit_once(fid, Mt, St, SS, w, keep, K, memo=None):
    """All fragments with >= 2 kept groups; per-group d, per-fragment cov pieces, chi-square.

    ``memo`` (dict, updated): the iterates of the last round per batch width
    m (:class:`_Trajectory`); a fragment the gate left unchanged is not
    iterated again.
    """
    memo = {} if memo is None else memo
    G = len(fid)
    d = np.full(G, np.nan)
    chi2 = np.full(G, np.nan)
    blocks = []                                    # (group index matrix (F, m), cov (F, m, m), speed (F,))
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return d, chi2, blocks
    f = fid[idx]
    starts = np.flatnonzero(np.r_[True, f[1:] != f[:-1]])
    counts = np.diff(np.r_[starts, idx.size])
    for m in np.unique(counts):
        if m < 2:
            continue
        mat = idx[starts[counts == m][:, None] + np.arange(m)[None, :]]      # (F_m, m)
        dm, cov, c2, ok, speed, memo[m] = _solve_batch(Mt[mat], St[mat], SS[mat], w[mat], K, mat, memo.get(m))
        n_plots = Mt[mat][:, :, 0]
        dof = np.maximum(n_plots.sum(axis=1) - (K + m), 1)
        scale = np.maximum(c2.sum(axis=1) / dof, 1.0)
        good = ok & np.isfinite(dm).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
        d[mat[good]] = dm[good]
        chi2[mat[good]] = c2[good]
        blocks.append((mat[good], cov[good] * scale[good, None, None], np.abs(speed[good])))
    return d, chi2, blocks


def fit(mom: dict, var_along_m2: np.ndarray, shift_m: np.ndarray | None = None,
        degree: int = DEGREE, gate_p: float | None = GROUP_GATE_P) -> FragmentOffsets:
    """The previous :func:`pipeline.estimate.timing_fit.fit`: same arguments, same result type."""
    K, fid, radar, n, Mt, St, SS, w, keep, limit = _inputs(mom, var_along_m2, shift_m, degree, gate_p)
    memo: dict = {}
    for round_ in range(GATE_ROUNDS):
        d, chi2, blocks = _fit_once(fid, Mt, St, SS, w, keep, K, memo)
        ratio = np.where(keep & np.isfinite(chi2), chi2 / limit, 0.0)
        if not (ratio > 1.0).any() or round_ == GATE_ROUNDS - 1:
            break
        # Only each fragment's worst group goes: one bad group inflates the
        # others' residuals too, until it is out.
        worst = np.zeros(int(fid.max()) + 1)
        np.maximum.at(worst, fid, ratio)
        keep = keep & ~((ratio > 1.0) & (ratio == worst[fid]))
    n_gated = int(np.sum(np.isfinite(w) & (n > K + 1) & ~keep))
    out = {k: [] for k in ("fid", "a", "b", "o", "v", "n", "ga", "gb", "speed")}
    for mat, cov, speed in blocks:
        m = mat.shape[1]
        ia, ib = np.triu_indices(m, 1)
        out["fid"].append(np.repeat(fid[mat[:, 0]], len(ia)))
        out["a"].append(radar[mat[:, ia]].ravel())
        out["b"].append(radar[mat[:, ib]].ravel())
        out["o"].append((d[mat[:, ia]] - d[mat[:, ib]]).ravel())
        out["v"].append((cov[:, ia, ia] + cov[:, ib, ib] - 2.0 * cov[:, ia, ib]).ravel())
        out["n"].append((n[mat[:, ia]] + n[mat[:, ib]]).ravel())
        out["ga"].append(mat[:, ia].ravel())
        out["gb"].append(mat[:, ib].ravel())
        out["speed"].append(np.repeat(speed, len(ia)))
    cat = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in out.items()}
    return FragmentOffsets(cat["fid"].astype(np.int64), cat["a"].astype(np.int64), cat["b"].astype(np.int64),
                           cat["o"], cat["v"], cat["n"], cat["ga"].astype(np.int64), cat["gb"].astype(np.int64),
                           cat["speed"], n_gated)
