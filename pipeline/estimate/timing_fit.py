"""Per-fragment clock offsets by one joint along-track fit (method stage 4, first half).

In a fragment every radar r sees the same along-track motion ``S`` (metres
along the fragment's mean line, a function of true time), at its own time
stamps ``t = true time + d_r`` (``d_r``: the radar's clock offset, s).  The
fit models ``S`` as a polynomial of degree ``DEGREE`` in the true time,
shared by all radars, so a constant along-track acceleration (degree 2) is
exact, not a bias: the plot at time stamp ``t`` of radar r is at
``S(t - d_r)`` plus noise of the radar's modelled along-track variance
(``Alignment.g_var_along``, m^2).  Gauss-Newton on (polynomial, d_r) per
fragment, with the first radar's ``d`` held at zero (only differences are
observed inside a fragment), gives every pair's offset ``d_a - d_b`` and its
covariance.  The normal equations need only power sums of each group's
plots (:func:`pipeline.estimate.timing.track_moments`).  They are an
arrowhead (the offsets' block is diagonal), solved for all fragments at
once on flat per-group arrays by eliminating the offsets (a Schur
complement of the K+1 motion coefficients per fragment); each fragment
iterates until its own step is below GN_TOLERANCE_S.

Groups whose scatter about the fitted motion fails a chi-square test against
their modelled noise (an unmodelled manoeuvre, a gross along-track outlier)
are dropped and the fragment refitted; a fragment's covariance is scaled by
its residual chi-square per degree of freedom where that exceeds one.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pipeline.estimate import noise
from pipeline.estimate.compute import COMPUTE_THREADS
from pipeline.estimate.timing_inverse import stacked_inverse

# Degree of the shared along-track motion in true time: 2 is exact under
# constant acceleration.  Measured on 8-radar half hours with speed changes of
# up to 6 % (seeds 3, 4): clock RMS 8.9/7.2 ms (degree 1), 7.1/6.0 (2),
# 8.6/7.1 (3): the cubic's extra parameter costs more than it follows.
DEGREE = 2
MAX_DEGREE = 3                    # group_moments.sql sums powers up to 2 * MAX_DEGREE
GN_ITERATIONS = 8
GN_TOLERANCE_S = 1e-6
GROUP_GATE_P = 0.9999             # chi-square quantile of a group's scatter about the fit
GATE_ROUNDS = 4
MIN_SPEED_MPS = 1.0
# The fit runs on COMPUTE_THREADS threads (the second core idles in this stage
# otherwise); the fewest groups a thread is given: below, it costs more than it saves.
MIN_GROUPS_PER_THREAD = 4000
# Binomial coefficients C(n, j), n, j <= 2 * MAX_DEGREE, as floats (exact).
_BINOMIAL = np.array([[float(math.comb(n, j)) for j in range(2 * MAX_DEGREE + 1)]
                      for n in range(2 * MAX_DEGREE + 1)])


@dataclass
class FragmentOffsets:
    """Per (fragment, radar pair a < b): offset of a relative to b (s), its variance (s^2), plots."""
    fid: np.ndarray
    radar_a: np.ndarray
    radar_b: np.ndarray
    offset_s: np.ndarray
    var_s2: np.ndarray
    n_plots: np.ndarray
    group_a: np.ndarray           # rows of the moments (groups) the pair's radars come from
    group_b: np.ndarray
    speed_mps: np.ndarray         # the fragment's fitted along-track speed at its centre time
    n_groups_gated: int = 0


def _shifted(raw: np.ndarray, d: np.ndarray, order: int) -> np.ndarray:
    """Power sums about a shifted origin, per group: sum (u - d)^n = sum_j C(n, j) (-d)^(n-j) sum u^j.

    ``raw`` (G, >= order+1) the sums of u^j, ``d`` (G,); returns (G, order+1), n <= order.
    """
    cols = [np.ascontiguousarray(raw[:, j]) for j in range(order + 1)]
    neg = [np.ones_like(d), -d]
    for _ in range(2, order + 1):
        neg.append(neg[-1] * neg[1])
    out = np.empty((order + 1, len(d)))
    for n in range(order + 1):
        acc = out[n]
        np.multiply(cols[n], 1.0, out=acc)
        for j in range(n):
            # C(n, j) (-d)^(n-j) sum u^j, added in place (no temporaries of the whole stack).
            acc += _BINOMIAL[n, j] * neg[n - j] * cols[j]
    return out.T


@dataclass
class _Groups:
    """The kept groups of some fragments, flat: rows of the moments, contiguous per fragment.

    ``seg`` (F,): where each fragment's groups start in ``rows``; ``fr`` (G,)
    the fragment (0..F-1) of each group; ``ref`` (G,) True for the first
    group of each fragment, whose offset is held at zero.
    """
    rows: np.ndarray
    seg: np.ndarray
    fr: np.ndarray
    ref: np.ndarray

    @classmethod
    def of(cls, rows: np.ndarray, fid: np.ndarray) -> "_Groups":
        f = fid[rows]
        first = np.r_[True, f[1:] != f[:-1]] if len(f) else np.zeros(0, bool)
        return cls(rows, np.flatnonzero(first), np.cumsum(first) - 1, first)

    def sub(self, frag_mask: np.ndarray) -> "_Groups":
        """The groups of the fragments ``frag_mask`` (F,) selects, renumbered."""
        g = frag_mask[self.fr]
        ref = self.ref[g]
        return _Groups(self.rows[g], np.flatnonzero(ref), np.cumsum(ref) - 1, ref)

    def per_fragment(self, x: np.ndarray) -> np.ndarray:
        """Sum over each fragment's groups of ``x`` (G, ...)."""
        return np.add.reduceat(x, self.seg, axis=0)


def _take(x: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``x[rows]`` of an array of rows (G, ...): numpy's fancy index of a 2-D array costs ~5x this take."""
    return np.take(x, rows, axis=0)


def _hankel(k: int) -> np.ndarray:
    """(k, k) indices i + j: a matrix of power sums (sum u^(i+j)) as a gather of one row of them."""
    return np.add.outer(np.arange(k), np.arange(k))


def _schur(gr: _Groups, A, g_p, b, D, g_d, held):
    """Solve the arrowhead normal equations of fragments by eliminating their diagonal block.

    Per fragment ``[[A, B], [B^T, diag(D)]] [x_p; x_d] = [g_p; g_d]``: ``A``
    (F, k, k) summed over its groups, ``g_p`` (G, k) each group's share of
    the right-hand side; B's columns the groups' couplings ``b`` (G, k), ``D``
    and ``g_d`` (G,); groups ``held`` (a fragment's reference) are not
    unknowns.  Returns x_p (F, k), x_d (G,) (0 where held), the Schur
    complement's inverse ``S^-1`` (F, k, k), 1/D and ``v = b / D`` (G, k) (0
    where held): the inverse normal matrix's offset block is ``diag(1/D) + V
    S^-1 V^T`` (V the fragment's rows of v).
    """
    k = b.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = np.where(held, 0.0, 1.0 / np.where(held, 1.0, D))
    v = b * inv_d[:, None]
    # v b^T is symmetric (v = b / D): its upper triangle, summed, then mirrored.
    iu, ju = np.triu_indices(k)
    vb = gr.per_fragment(v[:, iu] * b[:, ju])
    S = A.copy()
    S[:, iu, ju] -= vb
    S[:, ju, iu] = S[:, iu, ju]
    Si = stacked_inverse(S)
    # One sum per fragment of the eliminated right-hand side: g_p - V g_d.
    x_p = np.einsum("fij,fj->fi", Si, gr.per_fragment(g_p - v * g_d[:, None]))
    x_d = inv_d * g_d - np.einsum("gk,gk->g", v, _take(x_p, gr.fr))
    return x_p, x_d, Si, inv_d, v


def _start(gr: _Groups, Mt, St, w, K):
    """The linear start: per-radar intercepts with shared higher terms (d = 0).

    Returns p (F, K+1), d (G,), ok (F,): fast enough to time.
    """
    # Every group's intercept is an unknown of the start: none is held.
    h, c, _, _, _ = _schur(gr, gr.per_fragment(w[:, None] * Mt)[:, 2 + _hankel(K)],
                           w[:, None] * St[:, 1:], w[:, None] * Mt[:, 1:K + 1],
                           w * Mt[:, 0], w * St[:, 0], np.zeros(len(w), bool))
    speed = h[:, 0]
    ok = np.abs(speed) > MIN_SPEED_MPS
    speed = np.where(ok, speed, 1.0)
    c_ref = c[gr.seg]
    d = -(c - c_ref[gr.fr]) / speed[gr.fr]
    return np.concatenate([c_ref[:, None], h], axis=1), d, ok


def _gn_terms(Mt, St, w, d, p, K):
    """One Gauss-Newton linearisation of groups at (p per group (G, K+1), d (G,)).

    Unknowns: the K+1 coefficients of the motion (shared by a fragment's
    groups), then each group's offset.  Returns each group's weighted power
    sums about its offset ``w Mu`` (G, 2K+1), whose Hankel matrix
    (:func:`_hankel`) is its share of the coefficients' block ``A``, its
    share of their right-hand side (G, K+1), its coupling ``b`` (G, K+1),
    its offset's curvature ``D`` (G,) and right-hand side (G,).
    """
    Mu = _shifted(Mt, d, 2 * K)
    Su = _shifted(St, d, K)
    dp = p[:, 1:] * np.arange(1, K + 1)                        # P'(u) coefficients of u^(k-1)
    # Sums over k of a coefficient times Mu[j + k] are Hankel products: slices of Mu, no gathers.
    pred = sum(p[:, k, None] * Mu[:, k:k + K + 1] for k in range(K + 1))            # sum P(u) u^j
    dpm = sum(dp[:, k, None] * Mu[:, k:k + K + 1] for k in range(K))                # sum P'(u) u^j
    b = -w[:, None] * dpm
    D = w * np.einsum("ga,ga->g", dp, dpm[:, :K])
    g_p = w[:, None] * (Su - pred)
    sp = np.einsum("ga,ga->g", dp, Su[:, :K])
    pp = np.einsum("ga,ga->g", dp, pred[:, :K])
    Mu *= w[:, None]
    return Mu, g_p, b, D, -w * (sp - pp)


@dataclass
class _State:
    """A fit of fragments: per group (G,) offset s, chi-square, 1/D, V (G, K+1) (NaN where not
    fitted); per fragment S^-1, covariance scale, speed (m/s), good.  In :func:`fit`, the gate
    rounds' fit so far (groups by moment row, fragments by fid)."""
    d: np.ndarray
    chi2: np.ndarray
    inv_d: np.ndarray
    v: np.ndarray
    Si: np.ndarray
    scale: np.ndarray
    speed: np.ndarray
    good: np.ndarray

    @classmethod
    def empty(cls, G: int, F: int, K: int) -> "_State":
        return cls(np.full(G, np.nan), np.full(G, np.nan), np.full(G, np.nan), np.full((G, K + 1), np.nan),
                   np.full((F, K + 1, K + 1), np.nan), np.full(F, np.nan), np.full(F, np.nan), np.zeros(F, bool))

    def refit(self, frags, keep, fid, Mt, St, SS, w, K, threads: int = 1) -> None:
        """Fit again the fragments ``frags`` (by fid) on their kept groups (those with >= 2), on ``threads``."""
        mine = frags[fid]
        for a in (self.d, self.chi2, self.inv_d, self.v):
            a[mine] = np.nan
        self.good[frags] = False
        sel = keep & mine
        count = np.bincount(fid[sel], minlength=len(frags))
        rows = np.flatnonzero(sel & (count[fid] >= 2))
        if rows.size == 0:
            return
        parts = _split(rows, fid, threads)
        if len(parts) == 1:
            results = [_fit_fragments(_Groups.of(rows, fid), Mt, St, SS, w, K)]
        else:
            # Each fragment's fit depends on its own groups only: halves of
            # the fragments fit on two threads give what one fit of all gives
            # (numpy releases the GIL in the loops over their groups).
            with ThreadPoolExecutor(max_workers=len(parts) - 1, thread_name_prefix="radalign-clock") as pool:
                later = [pool.submit(_fit_fragments, _Groups.of(r, fid), Mt, St, SS, w, K) for r in parts[1:]]
                results = [_fit_fragments(_Groups.of(parts[0], fid), Mt, St, SS, w, K)]
                results += [f.result() for f in later]
        for part, res in zip(parts, results):
            self._store(part, fid, res)

    def _store(self, rows, fid, res: "_State") -> None:
        """Write the fit ``res`` of the groups ``rows`` (contiguous per fragment) into this state."""
        first = np.r_[True, fid[rows[1:]] != fid[rows[:-1]]]
        g_ok = res.good[np.cumsum(first) - 1]
        at = rows[g_ok]
        self.d[at], self.chi2[at], self.inv_d[at], self.v[at] = res.d[g_ok], res.chi2[g_ok], res.inv_d[g_ok], \
            np.compress(g_ok, res.v, axis=0)
        f = fid[rows[first]]
        self.Si[f], self.scale[f], self.speed[f], self.good[f] = res.Si, res.scale, res.speed, res.good


def _split(rows: np.ndarray, fid: np.ndarray, threads: int) -> list[np.ndarray]:
    """``rows`` (sorted by fid) cut into ``threads`` parts of whole fragments, one part when few groups."""
    if threads < 2 or len(rows) < 2 * MIN_GROUPS_PER_THREAD:
        return [rows]
    cuts = []
    for i in range(1, threads):
        at = len(rows) * i // threads
        # Moved back to its fragment's first group: a fragment is never split.
        at = int(np.searchsorted(fid[rows], fid[rows[at]], side="left")) if at else 0
        cuts.append(at)
    return [p for p in np.split(rows, cuts) if len(p)]


def _fit_fragments(gr: _Groups, Mt, St, SS, w, K) -> _State:
    """Gauss-Newton per fragment from the linear start, each until its own step is below the tolerance.

    A fragment stops at the first step whose offsets all move less than
    GN_TOLERANCE_S (or after GN_ITERATIONS); its covariance is that of the
    normal equations of its last step.  Each fragment's result depends on
    its own groups only, so fitting a subset gives what fitting all would.
    """
    F, G = len(gr.seg), len(gr.rows)
    Mt, St, SS, w = _take(Mt, gr.rows), _take(St, gr.rows), SS[gr.rows], w[gr.rows]
    p, d, ok = _start(gr, Mt, St, w, K)
    Si = np.full((F, K + 1, K + 1), np.nan)
    inv_d = np.full(G, np.nan)
    v = np.full((G, K + 1), np.nan)
    # A fragment too slow to time (not ok) is not iterated: its results are not used.
    # The fragments still iterating, compacted as they stop, hold their groups'
    # inputs and their fit so far; a fragment's results are written out once, at
    # its last step (not scattered into the whole arrays on every step).
    fa = np.flatnonzero(ok)
    if ok.all():
        sub, ga, Mt_a, St_a, w_a = gr, np.arange(G), Mt, St, w
    else:
        sub, ga = gr.sub(ok), np.flatnonzero(ok[gr.fr])
        Mt_a, St_a, w_a = _take(Mt, ga), _take(St, ga), w[ga]
    p_a, d_a = _take(p, fa), d[ga]
    hk = _hankel(K + 1)
    for step in range(GN_ITERATIONS):
        if len(fa) == 0:
            break
        wMu, g_p, b, D, g_d = _gn_terms(Mt_a, St_a, w_a, d_a, _take(p_a, sub.fr), K)
        x_p, x_d, Si_a, inv_d_a, v_a = _schur(sub, np.take(sub.per_fragment(wMu), hk, axis=1), g_p, b, D, g_d, sub.ref)
        p_a += x_p
        d_a += x_d
        # A NaN step (a singular fragment) stops it too: its offsets stay NaN and are not used.
        failed = np.logical_or.reduceat(~np.isfinite(x_d), sub.seg)
        moving = np.logical_or.reduceat(np.abs(x_d) >= GN_TOLERANCE_S, sub.seg)
        go_on = moving & ~failed if step < GN_ITERATIONS - 1 else np.zeros(len(fa), bool)
        if go_on.all():
            continue
        stop, g_stop = ~go_on, ~go_on[sub.fr]
        fs, gs = fa[stop], ga[g_stop]
        p[fs], Si[fs] = np.compress(stop, p_a, axis=0), np.compress(stop, Si_a, axis=0)
        d[gs], inv_d[gs], v[gs] = d_a[g_stop], inv_d_a[g_stop], np.compress(g_stop, v_a, axis=0)
        g_on = ~g_stop
        fa, ga, sub = fa[go_on], ga[g_on], sub.sub(go_on)
        Mt_a, St_a, w_a, d_a = np.compress(g_on, Mt_a, axis=0), np.compress(g_on, St_a, axis=0), w_a[g_on], d_a[g_on]
        p_a = np.compress(go_on, p_a, axis=0)
    pg = _take(p, gr.fr)
    Mu = _shifted(Mt, d, 2 * K)
    Su = _shifted(St, d, K)
    chi2 = w * (SS - 2.0 * np.einsum("gk,gk->g", pg, Su) + np.einsum("gj,gk,gjk->g", pg, pg, np.take(Mu, hk, axis=1)))
    chi2 = np.maximum(chi2, 0.0)
    m = np.diff(np.r_[gr.seg, G])
    dof = np.maximum(gr.per_fragment(Mt[:, 0]) - (K + m), 1)
    scale = np.maximum(gr.per_fragment(chi2) / dof, 1.0)
    finite_g = np.isfinite(d) & np.isfinite(inv_d) & np.isfinite(v).all(axis=1)
    good = ok & np.isfinite(Si).all(axis=(1, 2)) & (np.add.reduceat((~finite_g).astype(int), gr.seg) == 0)
    return _State(d, chi2, inv_d, v, Si, scale, np.abs(p[:, 1]), good)


def _inputs(mom: dict, var_along_m2, shift_m, degree: int, gate_p):
    """:func:`fit`'s arguments as arrays: K, fid, radar, n, time sums Mt (G, 2K+1), along sums
    St (G, K+1) (shifted by ``shift_m``), SS, weights w (1/m^2), groups kept, gate limits."""
    if not 1 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree must be in 1..{MAX_DEGREE}")
    K = degree
    fid = np.asarray(mom["fid"], dtype=np.int64)
    if np.any(np.diff(fid) < 0):
        raise ValueError("the moments' rows must be sorted by fid (each fragment's groups together)")
    radar = np.asarray(mom["radar"], dtype=np.int64)
    n = np.asarray(mom["n"], dtype=float)
    Mt = np.stack([n] + [np.asarray(mom[f"t{k}"], dtype=float) for k in range(1, 2 * K + 1)], -1)
    St = np.stack([np.asarray(mom[f"s{k}"], dtype=float) for k in range(K + 1)], -1)
    SS = np.asarray(mom["ss"], dtype=float)
    if shift_m is not None:
        c = np.nan_to_num(np.asarray(shift_m, dtype=float))
        SS = SS - 2.0 * c * St[:, 0] + c * c * n
        St = St - c[:, None] * Mt[:, :K + 1]
    w = 1.0 / np.asarray(var_along_m2, dtype=float)
    keep = np.isfinite(w) & (w > 0) & (n > K + 1)
    dof = np.maximum(n - 1, 1).astype(np.int64)
    limit = noise.chi2_ratio(gate_p, dof) * dof if gate_p is not None else np.full(len(n), np.inf)
    return K, fid, radar, n, Mt, St, SS, w, keep, limit


def fit(mom: dict, var_along_m2: np.ndarray, shift_m: np.ndarray | None = None,
        degree: int = DEGREE, gate_p: float | None = GROUP_GATE_P, threads: int = COMPUTE_THREADS) -> FragmentOffsets:
    """Pair offsets per fragment from group power sums (rows sorted by fid, radar).

    ``var_along_m2`` (G,): per-plot along-track noise variance of each group,
    m^2.  ``shift_m`` (G,): an along-track displacement of all of a group's
    plots to remove first (e.g. a transponder range offset seen along the
    track), m.  ``gate_p``: chi-square quantile of the group gate (None: no
    gate, every group kept).  A gate round refits only the fragments it
    took a group from (a fragment's fit depends on its own groups only).
    ``threads``: the fragments are fitted in that many parts at once (the
    same results: each part is whole fragments).
    """
    K, fid, radar, n, Mt, St, SS, w, keep, limit = _inputs(mom, var_along_m2, shift_m, degree, gate_p)
    state = _State.empty(len(fid), int(fid.max()) + 1 if len(fid) else 0, K)
    refit = np.ones(len(state.good), bool)
    for round_ in range(GATE_ROUNDS):
        state.refit(refit, keep, fid, Mt, St, SS, w, K, threads)
        ratio = np.where(keep & np.isfinite(state.chi2), state.chi2 / limit, 0.0)
        if not (ratio > 1.0).any() or round_ == GATE_ROUNDS - 1:
            break
        # Only each fragment's worst group goes: one bad group inflates the
        # others' residuals too, until it is out.
        # Rows are sorted by fid: each fragment's worst is a reduction over its segment.
        seg = np.flatnonzero(np.r_[True, fid[1:] != fid[:-1]])
        worst = np.repeat(np.maximum.reduceat(ratio, seg), np.diff(np.r_[seg, len(fid)]))
        drop = (ratio > 1.0) & (ratio == worst)
        keep = keep & ~drop
        refit = np.zeros(len(state.good), bool)
        refit[fid[drop]] = True
    n_gated = int(np.sum(np.isfinite(w) & (n > K + 1) & ~keep))
    return _pairs(state, keep, fid, radar, n, n_gated, threads)


_PAIR_COLUMNS = ("fid", "a", "b", "o", "v", "n", "ga", "gb", "speed")


def _pairs(state: _State, keep, fid, radar, n, n_gated, threads: int = 1) -> FragmentOffsets:
    """Every pair a < b of the kept groups of each good fragment, by fragment width, then fid.

    On ``threads`` parts of whole fragments at once (:func:`_split`); each
    width's rows are the parts' in fid order, so the rows are those of one part.
    """
    rows = np.flatnonzero(keep & state.good[fid])
    parts = _split(rows, fid, threads)
    if len(parts) == 1:
        made = [_pairs_by_width(state, parts[0], fid, radar, n)]
    else:
        with ThreadPoolExecutor(max_workers=len(parts) - 1, thread_name_prefix="radalign-clock") as pool:
            later = [pool.submit(_pairs_by_width, state, r, fid, radar, n) for r in parts[1:]]
            made = [_pairs_by_width(state, parts[0], fid, radar, n)] + [f.result() for f in later]
    widths = sorted(set().union(*made))
    cat = {k: (np.concatenate([part[m][i] for m in widths for part in made if m in part]) if widths
               else np.zeros(0)) for i, k in enumerate(_PAIR_COLUMNS)}
    as_int = {k: cat[k].astype(np.int64, copy=False) for k in ("fid", "a", "b", "ga", "gb")}
    return FragmentOffsets(as_int["fid"], as_int["a"], as_int["b"], cat["o"], cat["v"], cat["n"], as_int["ga"],
                           as_int["gb"], cat["speed"], n_gated)


def _pairs_by_width(state: _State, rows, fid, radar, n) -> dict:
    """:func:`_pairs` of the groups ``rows`` (whole fragments, sorted): per fragment width, _PAIR_COLUMNS' arrays."""
    out = {}
    if rows.size == 0:
        return out
    f = fid[rows]
    starts = np.flatnonzero(np.r_[True, f[1:] != f[:-1]])
    counts = np.diff(np.r_[starts, rows.size])
    for m in np.unique(counts):
        mat = rows[starts[counts == m][:, None] + np.arange(m)[None, :]]      # (F_m, m)
        ia, ib = np.triu_indices(m, 1)
        ff = fid[mat[:, 0]]
        ga, gb = mat[:, ia], mat[:, ib]
        dv = _take(state.v, ga) - _take(state.v, gb)                         # (F_m, pairs, K+1)
        var = state.inv_d[ga] + state.inv_d[gb] + np.einsum("fpi,fij,fpj->fp", dv, _take(state.Si, ff), dv)
        out[int(m)] = (np.repeat(ff, len(ia)), radar[ga].ravel(), radar[gb].ravel(),
                       (state.d[ga] - state.d[gb]).ravel(), (var * state.scale[ff][:, None]).ravel(),
                       (n[ga] + n[gb]).ravel(), ga.ravel(), gb.ravel(), np.repeat(state.speed[ff], len(ia)))
    return out
