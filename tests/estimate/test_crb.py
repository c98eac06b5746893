"""The Cramér-Rao bound's information (observability.line_information) against known values."""
from __future__ import annotations

import numpy as np

from pipeline.estimate import observability as obs
from pipeline.estimate.solve_normal import Aircraft, jacobian_matrix, normal_equations


def test_two_radars_one_line_closed_form():
    """One line seen by two radars in F fragments, radar 2's bias known: var(b1) = (s1^2 + s2^2) / F."""
    F, s1, s2 = 7, 30.0, 40.0
    fid = np.repeat(np.arange(F), 2)
    J = np.zeros((2 * F, 2))
    J[0::2, 0] = 1.0                  # radar 1's bias moves its coordinate by 1 m per m
    J[1::2, 1] = 1.0
    w = np.tile([1 / s1 ** 2, 1 / s2 ** 2], F)
    cov = obs.bound_covariance(obs.line_information(fid, J, w), np.array([True, False]))
    assert abs(cov[0, 0] - (s1 ** 2 + s2 ** 2) / F) < 1e-9 * cov[0, 0]
    # Both free: only the difference is determined, with the same variance.
    info = obs.line_information(fid, J, w)
    assert np.allclose(info, F / (s1 ** 2 + s2 ** 2) * np.array([[1.0, -1.0], [-1.0, 1.0]]), rtol=1e-12)
    assert np.isnan(obs.bound_covariance(info, np.array([True, True]))).all()


def _random_lines(seed, n_frag=30, P=5, n_air=6):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, 5, n_frag)
    fid = np.repeat(np.arange(n_frag), sizes)
    G = len(fid)
    f_air = rng.integers(0, n_air, n_frag)
    return (fid, rng.normal(size=(G, P)), rng.uniform(0.2, 2.0, G), rng.normal(size=G) * 1e3,
            rng.uniform(0.0, 3e-6, n_frag), rng.normal(size=G), f_air[fid], n_air)


def _dense_information(fid, J, w, along, heading, ja, air, n_air, inv_prior):
    """Every unknown explicit (theta, mu_f, phi_f, a_c); theta's block of the inverse, inverted."""
    G, P = J.shape
    F = int(fid.max()) + 1
    X = np.zeros((G, P + 2 * F + n_air))
    X[:, :P] = J
    X[np.arange(G), P + fid] = 1.0
    X[np.arange(G), P + F + fid] = along
    X[np.arange(G), P + 2 * F + air] = ja
    info = X.T @ (X * w[:, None])
    info[P + F + np.arange(F), P + F + np.arange(F)] += heading
    info[P + 2 * F + np.arange(n_air), P + 2 * F + np.arange(n_air)] += inv_prior
    return np.linalg.inv(np.linalg.inv(info)[:P, :P])


def test_profiled_information_equals_the_dense_problem():
    fid, J, w, along, heading, ja, air, n_air = _random_lines(1)
    got = obs.line_information(fid, J, w, along_m=along, heading_info=heading, ja=ja, air_index=air,
                               n_air=n_air, air_inv_prior=1 / 25.0 ** 2)
    want = _dense_information(fid, J, w, along, heading, ja, air, n_air, 1 / 25.0 ** 2)
    assert np.allclose(got, want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


def test_without_heading_it_is_the_solves_normal_matrix():
    """No heading nuisance: the same reduced matrix as the solve's normal equations."""
    fid, J, w, _along, _heading, ja, air, n_air = _random_lines(2, P=3)
    R, k = 3, 1
    ridx = np.random.default_rng(3).integers(0, R, len(fid))
    Jr, Jg = J[:, :1], J[:, 1:]
    full = jacobian_matrix(ridx, Jr, Jg, k, R * k + 2).toarray()
    ne = normal_equations(fid, ridx, Jr, Jg, ja, np.zeros(len(fid)), w, int(fid.max()) + 1, R * k + 2, k,
                          Aircraft(air, n_air, 1 / 25.0 ** 2), np.zeros(n_air))
    got = obs.line_information(fid, full, w, ja=ja, air_index=air, n_air=n_air, air_inv_prior=1 / 25.0 ** 2)
    assert np.allclose(got, ne.N, rtol=1e-9, atol=1e-12 * np.abs(ne.N).max())


def test_bound_is_the_spread_of_the_least_squares_estimate():
    """Seeded Gaussian data from the line model: the GLS estimate's spread over draws is the bound."""
    fid, J, w, along, heading, _ja, _air, _n = _random_lines(4, n_frag=60, P=3)
    info = obs.line_information(fid, J, w, along_m=along, heading_info=heading)
    cov = obs.bound_covariance(info, np.ones(3, bool))
    rng = np.random.default_rng(5)
    F = int(fid.max()) + 1
    X = np.concatenate([J, np.eye(F)[fid], np.eye(F)[fid] * along[:, None]], axis=1)
    theta = np.array([1.0, -2.0, 0.5])
    # The heading's own information is an observation of phi_f with that weight (whitened rows).
    Xw = np.concatenate([X * np.sqrt(w)[:, None],
                         np.concatenate([np.zeros((F, 3 + F)), np.diag(np.sqrt(heading))], axis=1)])
    gls = np.linalg.pinv(Xw)[:3]
    n_draws = 400
    mu = rng.normal(size=(n_draws, F)) * 100
    phi = rng.normal(size=(n_draws, F)) / np.sqrt(heading)
    y = J @ theta + mu[:, fid] + phi[:, fid] * along + rng.normal(size=(n_draws, len(fid))) / np.sqrt(w)
    obs_phi = phi + rng.normal(size=(n_draws, F)) / np.sqrt(heading)
    est = np.concatenate([y * np.sqrt(w), obs_phi * np.sqrt(heading)], axis=1) @ gls.T
    spread = np.var(est - theta, axis=0)
    # 400 draws: the variance is known to about +-7 % (1 sigma); 25 % is ~3.5 sigma.
    assert np.all(np.abs(spread / np.diag(cov) - 1.0) < 0.25), spread / np.diag(cov)


def test_bound_with_aircraft_offsets_is_the_spread_over_draws_of_the_offsets():
    """Offsets drawn N(0, sigma_a^2) each draw: the bound (prior information 1/sigma_a^2) is the
    spread of the estimate with that prior, including its direction the data cannot see (all
    parameters up and all offsets down, where J's columns sum to the offsets' column)."""
    rng = np.random.default_rng(6)
    n_frag, R, n_air, sigma_a = 80, 4, 10, 25.0
    sizes = rng.integers(2, R + 1, n_frag)
    fid = np.repeat(np.arange(n_frag), sizes)
    radar = np.concatenate([rng.choice(R, s, replace=False) for s in sizes])
    G = len(fid)
    ja = rng.uniform(-1.0, 1.0, G)
    J = np.zeros((G, R))
    J[np.arange(G), radar] = ja          # each radar's range bias: the offset's column on its groups
    air = rng.integers(0, n_air, n_frag)[fid]
    w = rng.uniform(0.5, 2.0, G) / 10.0 ** 2
    info = obs.line_information(fid, J, w, ja=ja, air_index=air, n_air=n_air, air_inv_prior=1 / sigma_a ** 2)
    cov = obs.bound_covariance(info, np.ones(R, bool))
    # GLS with every unknown explicit: theta, mu_f, a_c, and the prior rows a_c = 0.
    X = np.concatenate([J, np.eye(n_frag)[fid], np.eye(n_air)[air] * ja[:, None]], axis=1)
    Xw = np.concatenate([X * np.sqrt(w)[:, None],
                         np.concatenate([np.zeros((n_air, R + n_frag)), np.eye(n_air) / sigma_a], axis=1)])
    gls = np.linalg.pinv(Xw)[:R]
    n_draws = 3000
    a = rng.normal(size=(n_draws, n_air)) * sigma_a
    mu = rng.normal(size=(n_draws, n_frag)) * 100.0
    y = mu[:, fid] + a[:, air] * ja + rng.normal(size=(n_draws, G)) / np.sqrt(w)
    est = np.concatenate([y * np.sqrt(w), np.zeros((n_draws, n_air))], axis=1) @ gls.T
    common = est.mean(axis=1)
    v = np.full(R, 1.0 / R)
    # 3000 draws: a variance to about +-2.6 % (1 sigma); 10 % is ~4 sigma.
    assert abs(np.var(common) / (v @ cov @ v) - 1.0) < 0.1
    assert np.all(np.abs(np.var(est, axis=0) / np.diag(cov) - 1.0) < 0.1)
    # The common mode is the offsets' mean, known only through their prior: about sigma_a^2 / n_air.
    assert v @ cov @ v > 0.5 * sigma_a ** 2 / n_air
