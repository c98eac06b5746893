"""Normal equations of the robust solve: centred, with per-aircraft nuisances eliminated.

Entry point: :meth:`Layout.normal_equations` (a fit makes its :class:`Layout`, the
index arrays of its groups, once; :func:`normal_equations` makes one for a single
build).  Unknowns: theta (P: k per radar, then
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


class Layout:
    """The index arrays of one fit's normal equations, fixed over its iterations (the fit owns one).

    ``fid_local`` (G,) each group's fragment (0..n_frag-1), ``ridx`` (G,) its
    radar, ``k`` parameters per radar, ``n_radar_params`` (R*k) of the
    ``n_params`` parameters, ``air`` the aircraft nuisance (or None).  Each
    build (:meth:`normal_equations`) only multiplies and sums by these.
    """

    def __init__(self, fid_local, ridx, n_frag, k, n_radar_params, n_params, air: Aircraft | None,
                 pool=None):
        self.fid, self.ridx = np.asarray(fid_local, dtype=np.intp), np.asarray(ridx, dtype=np.intp)
        self.n_frag, self.k, self.n_r, self.P = int(n_frag), int(k), int(n_radar_params), int(n_params)
        self.air = air if air is not None and air.inv_prior > 0.0 else None
        self.n_radars = self.n_r // self.k
        self._kept: dict = {}          # scratch buffers of the builds (_buffers)
        G = len(self.fid)
        # ``pool`` (an executor of two threads): a layout of many groups is two layouts of
        # halves of its fragments, built and summed on the two threads (every sum is over
        # fragments; numpy releases the GIL in its loops over the groups).
        self.halves = self.pool = None
        if pool is not None and G >= PARALLEL_GROUPS and self.n_frag >= 2:
            self.pool = pool
            self.halves = [f.result() for f in [pool.submit(_Half, self, lo, hi)
                                                for lo, hi in _fragment_halves(self.fid, self.n_frag)]]
            return
        self._index(G)

    def _index(self, G: int) -> None:
        """The radars' slices and the fragments' pairs of groups (what each build sums by)."""
        kk = np.arange(self.k)[:, None]
        # Groups sorted by radar (as the solve's are): a radar's sums are sums of one slice.
        self.radar_starts = None
        if G and np.all(self.ridx[1:] >= self.ridx[:-1]):
            starts = np.searchsorted(self.ridx, np.arange(self.n_radars))
            self.radar_present = np.bincount(self.ridx, minlength=self.n_radars) > 0
            self.radar_starts = starts[self.radar_present]
        self.radar_cols = (self.ridx * self.k + kk).ravel()             # (k*G,) i major
        if self.air is not None:
            self.air_cols = self.radar_cols * self.air.n + np.tile(self.air.index, self.k)
        # Every pair of different groups of a fragment, (g, h) with radar(g) <= radar(h), sorted by
        # that pair of radars: the centring's cross terms of two radars are sums over one slice.
        order = np.argsort(_narrow(self.fid, self.n_frag), kind="stable")
        counts = np.bincount(self.fid, minlength=self.n_frag)
        f_sorted = self.fid[order]
        n_later = counts[f_sorted] - (np.arange(G) - (np.cumsum(counts) - counts)[f_sorted]) - 1
        g = np.repeat(order, n_later)
        later = np.arange(len(g)) - np.repeat(np.cumsum(n_later) - n_later, n_later)
        h = order[np.repeat(np.arange(G) + 1, n_later) + later]
        swap = self.ridx[g] > self.ridx[h]
        g, h = np.where(swap, h, g), np.where(swap, g, h)
        key = self.ridx[g] * self.n_radars + self.ridx[h]
        by_key = np.argsort(_narrow(key, self.n_radars ** 2), kind="stable")
        self.pair_g, self.pair_h, key = g[by_key], h[by_key], key[by_key]
        self.pair_starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, np.intp)
        a, b = key[self.pair_starts] // self.n_radars, key[self.pair_starts] % self.n_radars
        self.pair_rows = a[:, None, None] * self.k + np.arange(self.k)[None, :, None]    # (pairs of radars, k, 1)
        self.pair_cols = b[:, None, None] * self.k + np.arange(self.k)[None, None, :]    # (pairs of radars, 1, k)

    def normal_equations(self, J, Jg, ja, e, w, a_cur=None, anchor=None, delta=None) -> Normal:
        """Reduced normal equations at the current point.

        ``J`` (G, k) radar columns, ``Jg`` (G, n_g) global columns, ``ja`` (G,)
        the aircraft column (that of the range bias), ``e`` residuals, ``w``
        weights; ``a_cur`` (A,) the current aircraft offsets; ``anchor`` (A_info,
        r0) the anchors' quadratic cost on theta with ``delta`` the current increment.

        With ``x_g`` a group's Jacobian row and ``x~_g`` the same centred in its
        fragment, ``N = sum_g w_g x_g x~_g^T = sum_g w_g x_g x_g^T - sum_f S_f S_f^T / W_f``
        with ``S_f = sum_(g in f) w_g x_g``.  In the radar block, ``S_f S_f^T / W_f``
        is ``sum_(g, h in f) u_g u_h^T`` with ``u = w J / sqrt(W_f)``: its terms
        g = h join the first sum's, block diagonal in the radars; those of two
        groups sum over the fragments' pairs, a slice per pair of radars
        (:class:`Layout`).  Every block with a global column takes the centred
        global columns group by group.
        """
        if self.halves is None:
            N, grad, e_t, W_f, N_ta, N_aa, g_a = self._sums(J, Jg, ja, e, w)
        else:
            N, grad, e_t, W_f, N_ta, N_aa, g_a = self._sums_of_halves(J, Jg, ja, e, w)
        if anchor is not None:
            A_info, r0 = anchor
            N = N + A_info
            grad = grad + A_info @ (r0 + delta)
        air = self.air
        if air is not None:
            N_aa = N_aa + air.inv_prior
            g_a = g_a + air.inv_prior * a_cur
            N = N - _gram(N_ta / np.sqrt(N_aa)[None, :])
            grad = grad - np.einsum("pa,a->p", N_ta, g_a / N_aa)
        return Normal(N, grad, e_t, W_f, (self.ridx, J, Jg, self.k, self.P), N_ta, N_aa, g_a)

    def _sums_of_halves(self, J, Jg, ja, e, w):
        """:meth:`_sums` of the two halves on the pool's threads, joined."""
        parts = [f.result() for f in [self.pool.submit(h.sums, J, Jg, ja, e, w) for h in self.halves]]
        e_t = np.empty(len(self.fid))
        for h, part in zip(self.halves, parts):
            e_t[h.rows] = part[2]
        (N0, g0, _, W0, ta0, aa0, ga0), (N1, g1, _, W1, ta1, aa1, ga1) = parts
        air = self.air is not None
        return (N0 + N1, g0 + g1, e_t, np.concatenate([W0, W1]), ta0 + ta1 if air else None,
                aa0 + aa1 if air else None, ga0 + ga1 if air else None)

    def _sums(self, J, Jg, ja, e, w):
        """(N, grad, e_t, W_f, N_ta, N_aa, g_a) of these groups: the normal equations before the
        anchors and the aircraft's prior and elimination (sums over fragments, added across halves)."""
        fid, ridx, k, P, n_r, n_frag, R = self.fid, self.ridx, self.k, self.P, self.n_r, self.n_frag, self.n_radars
        n_g = Jg.shape[1]
        # The (G,) and (Q,) intermediates go to the layout's buffers: fresh arrays of this
        # size cost page faults on every build.
        buf, pair_buf = self._buffers(len(fid), 4 + 3 * k), self._buffers(len(self.pair_g), 2 * k + 1, "pairs")
        t1, t2, we, sw = buf[:4]
        Jc, wJ, u = buf[4:4 + k], buf[4 + k:4 + 2 * k], buf[4 + 2 * k:]
        W_f = np.bincount(fid, weights=w, minlength=n_frag)
        inv_W = 1.0 / np.maximum(W_f, 1e-300)
        np.multiply(w, e, out=we)
        e_t = e - self._of_fragment(np.bincount(fid, weights=we, minlength=n_frag) * inv_W, t1)
        for i in range(k):
            np.copyto(Jc[i], J[:, i])
            np.multiply(w, Jc[i], out=wJ[i])
        # u = w J / sqrt(W_f): the centring's share of groups g, h of one fragment is u_g u_h^T.
        self._of_fragment(np.sqrt(inv_W), sw)
        for i in range(k):
            np.multiply(wJ[i], sw, out=u[i])
        N_rr = np.zeros((n_r, n_r))
        blocks = N_rr.reshape(R, k, R, k)
        radars = np.arange(R)
        for i in range(k):
            for j in range(i, k):
                b = self._per_radar(np.subtract(np.multiply(wJ[i], Jc[j], out=t1), np.multiply(u[i], u[j], out=t2),
                                                out=t1))
                blocks[radars, i, radars, j] = b
                blocks[radars, j, radars, i] = b
        if len(self.pair_starts):
            u_g, u_h, prod = pair_buf[:k], pair_buf[k:2 * k], pair_buf[2 * k]
            for i in range(k):
                np.take(u[i], self.pair_g, out=u_g[i], mode="clip")
                np.take(u[i], self.pair_h, out=u_h[i], mode="clip")
            cross = np.empty((len(self.pair_starts), k, k))
            for i in range(k):
                for j in range(k):
                    cross[:, i, j] = np.add.reduceat(np.multiply(u_g[i], u_h[j], out=prod), self.pair_starts)
            N_rr[self.pair_rows, self.pair_cols] -= cross
            N_rr[self.pair_cols.transpose(0, 2, 1), self.pair_rows.transpose(0, 2, 1)] -= cross.transpose(0, 2, 1)
        N = np.zeros((P, P))
        # Summed in different orders, the two halves agree only to rounding: the lower mirrors the upper.
        N[:n_r, :n_r] = np.triu(N_rr) + np.triu(N_rr, 1).T
        np.multiply(w, e_t, out=we)
        grad = np.zeros(P)
        grad[:n_r] = self._radar_columns(Jc, we, t1)
        if n_g:
            # Contiguous (n_g, G) rows: a matrix product of strided columns misses BLAS.
            Jg_rows = np.ascontiguousarray(Jg.T)
            wJg_t = (Jg_rows - _fragment_means(fid, w, Jg_rows, inv_W)) * w
            rg = np.stack([self._radar_columns(Jc, wJg_t[j], t1) for j in range(n_g)], -1)
            N[:n_r, n_r:] = rg
            N[n_r:, :n_r] = rg.T
            N[n_r:, n_r:] = np.einsum("ig,jg->ij", Jg_rows, wJg_t)      # (not BLAS: see _gram)
            grad[n_r:] = np.einsum("jg,g->j", Jg_rows, we)
        N_ta = N_aa = g_a = None
        air = self.air
        if air is not None:
            ja_t = ja - self._of_fragment(np.bincount(fid, weights=np.multiply(w, ja, out=t1), minlength=n_frag)
                                          * inv_W, t2)
            wa = np.multiply(w, ja_t, out=we)
            by_column = self._buffers(k * len(fid), 1, "columns")[0]
            for i, c in enumerate(Jc):
                np.multiply(c, wa, out=by_column[i * len(fid):(i + 1) * len(fid)])
            N_ta = np.zeros((P, air.n))
            N_ta[:n_r] = np.bincount(self.air_cols, weights=by_column, minlength=n_r * air.n).reshape(n_r, air.n)
            for j in range(n_g):
                N_ta[n_r + j] = np.bincount(air.index, weights=np.multiply(Jg_rows[j], wa, out=t1), minlength=air.n)
            N_aa = np.bincount(air.index, weights=np.multiply(wa, ja_t, out=t1), minlength=air.n)
            g_a = np.bincount(air.index, weights=np.multiply(wa, e_t, out=t1), minlength=air.n)
        return N, grad, e_t, W_f, N_ta, N_aa, g_a

    def _per_radar(self, values) -> np.ndarray:
        """(R,) sums of ``values`` (G,) over each radar's groups."""
        if self.radar_starts is None:
            return np.bincount(self.ridx, weights=values, minlength=self.n_radars)
        out = np.zeros(self.n_radars)
        out[self.radar_present] = np.add.reduceat(values, self.radar_starts)
        return out

    def _radar_columns(self, Jc, values, scratch) -> np.ndarray:
        """(R*k,) sums over each radar's groups of its columns ``Jc`` (k arrays (G,)) times ``values``."""
        out = np.empty(self.n_r)
        for i, c in enumerate(Jc):
            out[i::self.k] = self._per_radar(np.multiply(c, values, out=scratch))
        return out

    def _of_fragment(self, per_fragment, out) -> np.ndarray:
        """(G,) each group's fragment's value of ``per_fragment`` (F,), into ``out``."""
        return np.take(per_fragment, self.fid, out=out, mode="clip")

    def _buffers(self, size: int, count: int, name: str = "groups") -> list:
        """``count`` float arrays of ``size`` kept by the layout for its builds (made on first use)."""
        kept = self._kept.get(name)
        if kept is None or len(kept) < count or (count and kept[0].shape != (size,)):
            kept = self._kept[name] = [np.empty(size) for _ in range(count)]
        return kept[:count]


class _Half(Layout):
    """The layout of the groups of fragments ``lo`` to ``hi`` (numbered from 0) of ``whole``."""

    def __init__(self, whole: Layout, lo: int, hi: int):
        rows = np.flatnonzero((whole.fid >= lo) & (whole.fid < hi))
        # Groups ordered by half (order_in_halves): the half's arrays are views, not copies.
        contiguous = len(rows) and rows[-1] - rows[0] + 1 == len(rows)
        self.rows = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows
        air = whole.air
        air = None if air is None else Aircraft(air.index[self.rows], air.n, air.inv_prior)
        super().__init__(whole.fid[self.rows] - lo, whole.ridx[self.rows], hi - lo, whole.k, whole.n_r, whole.P,
                         air)

    def sums(self, J, Jg, ja, e, w):
        """:meth:`Layout._sums` of this half's rows of the whole's arrays."""
        rows = self.rows
        return self._sums(J[rows], Jg[rows], ja[rows], e[rows], w[rows])


def _fragment_halves(fid, n_frag: int) -> list:
    """Two ranges [lo, hi) of fragments with about half of the groups each."""
    cut = int(np.searchsorted(np.cumsum(np.bincount(fid, minlength=n_frag)), len(fid) // 2)) + 1
    cut = min(max(cut, 1), n_frag - 1)
    return [(0, cut), (cut, n_frag)]


def order_in_halves(fid_local, n_frag: int, ridx) -> np.ndarray:
    """(G,) an order of the groups: the first half of the fragments' (:class:`Layout`'s halves), then
    the second's, each sorted by radar (stable); plain by radar below PARALLEL_GROUPS groups."""
    by_radar = np.argsort(_narrow(np.asarray(ridx), np.iinfo(np.int16).max), kind="stable")
    if len(fid_local) < PARALLEL_GROUPS or n_frag < 2:
        return by_radar
    cut = _fragment_halves(fid_local, n_frag)[0][1]
    return by_radar[np.argsort(fid_local[by_radar] >= cut, kind="stable")]


def half_slices(fid_local, n_frag: int, ridx) -> list | None:
    """The two halves of :func:`order_in_halves` as slices of the groups, when they are so ordered."""
    if len(fid_local) < PARALLEL_GROUPS or n_frag < 2:
        return None
    cut = _fragment_halves(fid_local, n_frag)[0][1]
    second = np.asarray(fid_local) >= cut
    n0 = len(second) - int(np.count_nonzero(second))
    ordered = not second[:n0].any() and all(np.all(r[1:] >= r[:-1]) for r in (ridx[:n0], ridx[n0:]))
    return [slice(0, n0), slice(n0, len(second))] if ordered else None


def normal_equations(fid_local, ridx, J, Jg, ja, e, w, n_frag, n_params, k, air: Aircraft | None,
                     a_cur=None, anchor=None, delta=None) -> Normal:
    """:meth:`Layout.normal_equations` of a layout made for this one build (a fit keeps its layout)."""
    layout = Layout(fid_local, ridx, n_frag, k, n_params - Jg.shape[1], n_params, air)
    return layout.normal_equations(J, Jg, ja, e, w, a_cur, anchor, delta)


def _narrow(values, bound):
    """Non-negative integers below ``bound`` as int16 where they fit: numpy's stable sort is then a radix sort."""
    return values.astype(np.int16) if bound <= np.iinfo(np.int16).max else values


# A layout of at least this many groups is built and summed in two halves on threads.
PARALLEL_GROUPS = 20_000

# Products of at most this many multiply-adds run on one OpenBLAS thread: larger ones wake
# its threads, which then spin for a while after each call (CPU seconds burnt on the
# other core, many times the product's own, on a solve's many small products).
BLAS_SERIAL_MNK = 2 ** 17


def _gram(A) -> np.ndarray:
    """``A @ A.T`` of a wide (P, n) matrix, in column blocks small enough for one BLAS thread each."""
    P, n = A.shape
    block = max(1, BLAS_SERIAL_MNK // max(P * P, 1))
    if n <= block:
        return A @ A.T
    out = np.zeros((P, P))
    for lo in range(0, n, block):
        part = A[:, lo:lo + block]
        out += part @ part.T
    return out


def _fragment_means(fid_local, w, rows, inv_W):
    """(n, G) each group's fragment's w-weighted mean of the rows of ``rows`` (n, G)."""
    n_frag = len(inv_W)
    return np.stack([(np.bincount(fid_local, weights=w * x, minlength=n_frag) * inv_W)[fid_local] for x in rows])


def aircraft_step(ne: Normal, step_full: np.ndarray) -> np.ndarray | None:
    """The aircraft offsets' step that goes with a step of theta (back-substitution)."""
    if ne.N_aa is None:
        return None
    return -(ne.g_a + np.einsum("pa,p->a", ne.N_ta, step_full)) / ne.N_aa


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
    meat = _gram(Sm) * (used / max(used - 1, 1))
    if ne.N_aa is not None:
        # The residuals cannot show the offsets' common part (the fit absorbs
        # it): of aircraft c's offset a_c ~ N(0, 1/ip), theta's error carries
        # N_ta,c (ip / N_aa,c) a_c, whose variance is added here as the
        # anchors' is (N_aa with the prior; the range biases' common mode is
        # known only through it).
        ip = air.inv_prior
        f = ip * (ne.N_aa - ip) / ne.N_aa ** 3
        meat = meat + _gram(ne.N_ta * np.sqrt(f)[None, :])[np.ix_(mask, mask)]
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
