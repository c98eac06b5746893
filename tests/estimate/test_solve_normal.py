"""The reduced normal equations against the same problem solved densely (no simulation)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.estimate.solve_normal import Aircraft, Layout, aircraft_step, normal_equations


def _random_problem(seed=0, n_frag=40, R=5, k=2, n_g=2, n_air=9):
    rng = np.random.default_rng(seed)
    fid, ridx = [], []
    for f in range(n_frag):
        radars = rng.choice(R, size=rng.integers(2, R + 1), replace=False)
        fid += [f] * len(radars)
        ridx += list(radars)
    fid, ridx = np.array(fid), np.array(ridx)
    G = len(fid)
    f_air = rng.integers(0, n_air, n_frag)
    air = Aircraft(f_air[fid], n_air, 1.0 / 25.0 ** 2)
    J = rng.normal(size=(G, k))
    Jg = rng.normal(size=(G, n_g))
    ja = rng.normal(size=G)
    e = rng.normal(size=G) * 3.0
    w = rng.uniform(0.5, 2.0, G)
    return fid, ridx, J, Jg, ja, e, w, n_frag, R * k + n_g, k, air


def _dense_solution(fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air, a_cur, anchor):
    """Least squares with every unknown explicit: theta, aircraft offsets, fragment positions mu_f."""
    G = len(fid)
    X = np.zeros((G, P + air.n + n_frag))
    for j in range(k):
        X[np.arange(G), ridx * k + j] = J[:, j]
    X[:, P - Jg.shape[1]:P] = Jg
    X[np.arange(G), P + air.index] = ja
    X[np.arange(G), P + air.n + fid] = -1.0                 # e - mu_f
    sw = np.sqrt(w)
    rows = [X * sw[:, None]]
    rhs = [-(e + ja * a_cur[air.index]) * sw]
    # The prior a_total ~ N(0, sigma^2) on a_cur + step.
    prior = np.zeros((air.n, X.shape[1]))
    prior[:, P:P + air.n] = np.eye(air.n) * np.sqrt(air.inv_prior)
    rows.append(prior)
    rhs.append(-a_cur * np.sqrt(air.inv_prior))
    A_info, r0 = anchor
    vals, vecs = np.linalg.eigh(A_info)
    L = vecs * np.sqrt(np.maximum(vals, 0.0))       # A = L L^T
    anc = np.zeros((P, X.shape[1]))
    anc[:, :P] = L.T
    rows.append(anc)
    rhs.append(-L.T @ r0)
    sol = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return sol[:P], sol[P:P + air.n]


def test_schur_elimination_equals_the_dense_solution():
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem()
    # Residuals linear in the unknowns: e(step) = e + J step + ja a_step (the current a enters e).
    a_cur = np.random.default_rng(1).normal(size=air.n) * 5.0
    e_now = e + ja * a_cur[air.index]
    A_info = np.zeros((P, P))
    A_info[0, 0] = 4.0                              # an anchor on radar 0's azimuth
    r0 = np.zeros(P)
    r0[0] = 0.3
    ne = normal_equations(fid, ridx, J, Jg, ja, e_now, w, n_frag, P, k, air, a_cur, (A_info, r0), np.zeros(P))
    step = -np.linalg.solve(ne.N, ne.grad)
    step_a = aircraft_step(ne, step)
    theta_dense, a_dense = _dense_solution(fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air, a_cur, (A_info, r0))
    assert np.allclose(step, theta_dense, atol=1e-9, rtol=1e-7)
    assert np.allclose(step_a, a_dense, atol=1e-9, rtol=1e-7)


def _pair_normal(fid, ridx, J, Jg, w, n_frag, P, k):
    """The normal matrix (no aircraft, no anchors) as summed before the layout: group by group with its
    own centring share, and over every pair of groups of a fragment their cross terms."""
    W_f = np.bincount(fid, weights=w, minlength=n_frag)
    G, n_r = len(fid), P - Jg.shape[1]
    X = np.zeros((G, P))
    for j in range(k):
        X[np.arange(G), ridx * k + j] = J[:, j]
    X[:, n_r:] = Jg
    N = np.zeros((P, P))
    for g in range(G):
        N += (w[g] - w[g] ** 2 / W_f[fid[g]]) * np.outer(X[g], X[g])
        for h in np.flatnonzero(fid == fid[g]):
            if h != g:
                N -= w[g] * w[h] / W_f[fid[g]] * np.outer(X[g], X[h])
    return N


@pytest.mark.parametrize("k, n_g, by_radar", [(2, 0, True), (2, 2, False), (3, 1, True)])
def test_layout_sums_equal_the_pairs_group_by_group(k, n_g, by_radar):
    """The layout's slices of pairs of radars (groups sorted by radar or not) against the pairwise sums."""
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=7, n_frag=30, R=6, k=k, n_g=n_g)
    order = np.argsort(ridx, kind="stable") if by_radar else np.random.default_rng(3).permutation(len(fid))
    fid, ridx, J, Jg, ja, e, w = (x[order] for x in (fid, ridx, J, Jg, ja, e, w))
    ref = _pair_normal(fid, ridx, J, Jg, w, n_frag, P, k)
    layout = Layout(fid, ridx, n_frag, k, P - n_g, P, None)
    assert (layout.radar_starts is not None) == by_radar
    ne = layout.normal_equations(J, Jg, ja, e, w)
    np.testing.assert_allclose(ne.N, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))
    np.testing.assert_array_equal(ne.N[:P - n_g, :P - n_g], ne.N[:P - n_g, :P - n_g].T)
    X = np.zeros((len(fid), P))
    for j in range(k):
        X[np.arange(len(fid)), ridx * k + j] = J[:, j]
    X[:, P - n_g:] = Jg
    np.testing.assert_allclose(ne.grad, X.T @ (w * ne.e_t), rtol=0, atol=1e-12 * np.max(np.abs(ne.grad)))


def test_jacobian_matrix_is_the_coo_built_matrix():
    """The CSR arrays built directly hold the same matrix, entry for entry, as the COO construction."""
    from scipy import sparse
    from pipeline.estimate.solve_normal import jacobian_matrix
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=3, k=3, n_g=2)
    Js = jacobian_matrix(ridx, J, Jg, k, P)
    G = len(ridx)
    rows = np.repeat(np.arange(G), k + 2)
    cols = np.concatenate([ridx[:, None] * k + np.arange(k), np.broadcast_to(P - 2 + np.arange(2), (G, 2))],
                          axis=1).ravel()
    ref = sparse.csr_matrix((np.concatenate([J, Jg], axis=1).ravel(), (rows, cols)), shape=(G, P))
    assert Js.has_sorted_indices
    np.testing.assert_array_equal(Js.indptr, ref.indptr)
    np.testing.assert_array_equal(Js.indices, ref.indices)
    np.testing.assert_array_equal(Js.data, ref.data)
    np.testing.assert_array_equal(Js.toarray()[np.arange(G), ridx * k + 1], J[:, 1])


def test_clustered_covariance_is_the_sandwich_of_the_sparse_scores():
    """The per-cluster score sums by bincount against the sparse product Js^T diag(w e_t) C."""
    from scipy import sparse
    from pipeline.estimate.solve_normal import clustered_covariance
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=2, k=3)
    a_cur = np.random.default_rng(1).normal(size=air.n)
    ne = normal_equations(fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air, a_cur)
    cov = clustered_covariance(ne, w, air.index, air.n, np.ones(P, bool), None, air, a_cur)
    G = len(w)
    C = sparse.csr_matrix((np.ones(G), (np.arange(G), air.index)), shape=(G, air.n))
    S = np.asarray((ne.Js.T.multiply((w * ne.e_t)[None, :]) @ C).todense())
    S = S - ne.N_ta * ((ne.g_a - air.inv_prior * a_cur) / ne.N_aa)[None, :]
    used = np.count_nonzero(np.abs(S).sum(axis=0) > 0)
    Ni = np.linalg.inv(ne.N)
    # The offsets' prior variance the residuals cannot show, aircraft by aircraft.
    prior_meat = sum(np.outer(ne.N_ta[:, c], ne.N_ta[:, c]) * air.inv_prior * (ne.N_aa[c] - air.inv_prior)
                     / ne.N_aa[c] ** 3 for c in range(air.n))
    ref = Ni @ (S @ S.T * (used / (used - 1)) + prior_meat) @ Ni
    assert used == air.n
    np.testing.assert_allclose(cov, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))


def _sandwich_and_spread(draws=300):
    """(mean clustered covariance, mean of its prior part, empirical covariance) of theta over draws.

    Offsets and noise are drawn anew each time; the offset's column is the
    range bias's (as in the solve), so the range biases' common mode is known
    only through the offsets' zero-mean prior.
    """
    from pipeline.estimate import solve_normal
    fid, ridx, J, Jg, ja, _, w, n_frag, P, k, air = _random_problem(seed=5, n_frag=150, R=5, k=2, n_g=0,
                                                                       n_air=40)
    ja = J[:, 1].copy()
    rng = np.random.default_rng(11)
    est, covs, prior_parts = [], [], []
    mask = np.ones(P, bool)
    for _ in range(draws):
        a_true = rng.normal(size=air.n) * 25.0
        e0 = ja * a_true[air.index] + rng.normal(size=len(w)) / np.sqrt(w)
        ne = normal_equations(fid, ridx, J, Jg, ja, e0, w, n_frag, P, k, air, np.zeros(air.n))
        step = -np.linalg.solve(ne.N, ne.grad)
        a_step = aircraft_step(ne, step)
        e1 = e0 + (J * step.reshape(-1, k)[ridx]).sum(axis=1) + ja * a_step[air.index]
        ne1 = normal_equations(fid, ridx, J, Jg, ja, e1, w, n_frag, P, k, air, a_step)
        covs.append(solve_normal.clustered_covariance(ne1, w, air.index, air.n, mask, None, air, a_step))
        Ni = np.linalg.inv(ne1.N)
        ip = air.inv_prior
        f = ip * (ne1.N_aa - ip) / ne1.N_aa ** 3
        prior_parts.append(Ni @ ((ne1.N_ta * f[None, :]) @ ne1.N_ta.T) @ Ni)
        est.append(step)
    return np.mean(covs, axis=0), np.mean(prior_parts, axis=0), np.cov(np.array(est).T)


def test_clustered_covariance_covers_the_offsets_common_mode():
    """Averaged over draws, the sandwich matches the estimator's spread, the range common mode included.

    Without the prior's share of the meat (the previous formula) the common
    mode's variance is understated: the residuals cannot show what the
    offsets absorb.
    """
    k, R = 2, 5
    common = np.zeros(R * k)
    common[1::k] = 1.0 / R                          # the mean of the range biases
    mean_cov, prior_part, spread = _sandwich_and_spread()
    d = np.sqrt(np.diag(mean_cov) / np.diag(spread))
    assert np.all(np.abs(d - 1.0) < 0.15), d
    ratio = np.sqrt(common @ mean_cov @ common / (common @ spread @ common))
    assert abs(ratio - 1.0) < 0.15, ratio
    old_ratio = np.sqrt(common @ (mean_cov - prior_part) @ common / (common @ spread @ common))
    assert old_ratio < 0.85, old_ratio


def test_gram_in_blocks_is_the_product():
    from pipeline.estimate import solve_normal
    A = np.random.default_rng(4).normal(size=(25, 1451))
    assert A.shape[1] > solve_normal.BLAS_SERIAL_MNK // 25 ** 2       # several blocks
    np.testing.assert_allclose(solve_normal._gram(A), A @ A.T, rtol=1e-12, atol=1e-12 * 1451)
    np.testing.assert_allclose(solve_normal._gram(A[:, :7]), A[:, :7] @ A[:, :7].T, rtol=1e-14)


@pytest.mark.parametrize("in_halves", [True, False])
def test_layout_in_two_halves_on_threads_equals_the_single_layout(monkeypatch, in_halves):
    """Built and summed in two halves of the fragments on two threads (groups ordered by half, whose
    halves are views, or in any order, whose halves are gathered): the single layout's equations."""
    from concurrent.futures import ThreadPoolExecutor
    from pipeline.estimate import solve_normal
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=11, n_frag=300, R=7, k=2, n_g=1,
                                                                    n_air=40)
    monkeypatch.setattr(solve_normal, "PARALLEL_GROUPS", 100)
    order = (solve_normal.order_in_halves(fid, n_frag, ridx) if in_halves
             else np.random.default_rng(5).permutation(len(fid)))
    fid, ridx, J, Jg, ja, e, w = (x[order] for x in (fid, ridx, J, Jg, ja, e, w))
    air = Aircraft(air.index[order], air.n, air.inv_prior)
    rng = np.random.default_rng(6)
    a_cur = rng.normal(size=air.n)
    A = rng.normal(size=(P, P))
    anchor, delta = (A @ A.T * 1e-3, rng.normal(size=P)), rng.normal(size=P) * 0.1
    one = Layout(fid, ridx, n_frag, k, P - 1, P, air).normal_equations(J, Jg, ja, e, w, a_cur, anchor, delta)
    with ThreadPoolExecutor(2) as pool:
        layout = Layout(fid, ridx, n_frag, k, P - 1, P, air, pool=pool)
        assert layout.halves is not None
        assert all(isinstance(h.rows, slice) for h in layout.halves) == in_halves
        assert (solve_normal.half_slices(fid, n_frag, ridx) is not None) == in_halves
        two = layout.normal_equations(J, Jg, ja, e, w, a_cur, anchor, delta)
    for name in ("N", "grad", "e_t", "W_f", "N_ta", "N_aa", "g_a"):
        a, b = getattr(one, name), getattr(two, name)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.max(np.abs(a)), err_msg=name)
    assert np.max(np.abs(two.N)) > 1.0 and np.max(np.abs(two.N_ta)) > 0.1


@pytest.mark.parametrize("in_halves", [True, False])
def test_gradient_round_on_the_kept_matrix_is_the_build_at_the_same_weights(monkeypatch, in_halves):
    """solve_frozen.gradient_round at new residuals (a step later), with the build's weights: the
    full build's gradient, centred residuals, fragment weights and aircraft half-gradient."""
    from concurrent.futures import ThreadPoolExecutor
    from pipeline.estimate import solve_normal
    from pipeline.estimate.solve_frozen import gradient_round
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=12, n_frag=300, R=7, k=2, n_g=1,
                                                                    n_air=40)
    monkeypatch.setattr(solve_normal, "PARALLEL_GROUPS", 100)
    order = solve_normal.order_in_halves(fid, n_frag, ridx)
    fid, ridx, J, Jg, ja, e, w = (x[order] for x in (fid, ridx, J, Jg, ja, e, w))
    air = Aircraft(air.index[order], air.n, air.inv_prior)
    rng = np.random.default_rng(7)
    a_cur, a_next = rng.normal(size=air.n), rng.normal(size=air.n)
    A = rng.normal(size=(P, P))
    anchor, delta = (A @ A.T * 1e-3, rng.normal(size=P) * 0.1), rng.normal(size=P) * 0.1
    e_next = e + rng.normal(size=len(e))
    with ThreadPoolExecutor(2) as pool:
        layout = Layout(fid, ridx, n_frag, k, P - 1, P, air, pool=pool if in_halves else None)
        assert (layout.halves is not None) == in_halves
        kept = layout.normal_equations(J, Jg, ja, e, w, a_cur, anchor, delta)
        full = layout.normal_equations(J, Jg, ja, e_next, w, a_next, anchor, 2 * delta)
        round_ = gradient_round(layout, kept, J, Jg, ja, e_next, w, a_next, anchor, 2 * delta)
    assert round_.N is kept.N
    for name in ("grad", "e_t", "W_f", "g_a"):
        a, b = getattr(full, name), getattr(round_, name)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * np.max(np.abs(a)), err_msg=name)
    assert np.max(np.abs(full.grad - kept.grad)) > 1.0


def test_current_weights_on_halves_are_those_of_one_piece(monkeypatch):
    """solve_frozen.current_weights on two threads' halves: the same bits as the centring and the
    Huber weights of the whole (solve_base.centre_in_fragments, solve_frozen.robust_weights)."""
    from concurrent.futures import ThreadPoolExecutor
    from pipeline.estimate import solve_normal
    from pipeline.estimate.solve_base import centre_in_fragments
    from pipeline.estimate.solve_frozen import current_weights, robust_weights
    fid, ridx, J, Jg, ja, e, w, n_frag, P, k, air = _random_problem(seed=13, n_frag=300, R=7, k=2, n_g=1,
                                                                    n_air=40)
    monkeypatch.setattr(solve_normal, "PARALLEL_GROUPS", 100)
    order = solve_normal.order_in_halves(fid, n_frag, ridx)
    fid, ridx, e, w = (x[order] for x in (fid, ridx, e, w))
    sqrt_w0 = np.sqrt(w * 1.5)
    ok = np.arange(len(e)) % 17 != 0
    rw = np.full(len(e), 0.5)
    e_t, W_f = centre_in_fragments(fid, w, e, n_frag)
    expected = np.where(ok, robust_weights(e_t, w, W_f[fid], sqrt_w0, 3.0), rw)
    assert 0 < np.count_nonzero(expected < 1.0) < np.count_nonzero(expected == 1.0)
    with ThreadPoolExecutor(2) as pool:
        layout = Layout(fid, ridx, n_frag, k, P - 1, P, None, pool=pool)
        assert layout.halves is not None
        np.testing.assert_array_equal(current_weights(layout, e, w, sqrt_w0, 3.0, ok, rw), expected)
