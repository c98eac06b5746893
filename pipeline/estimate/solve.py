"""Bias solver (method stage 3): one increment of every radar's biases.

Entry point: :func:`solve_increment`.

Model (exact geometry, no small-angle formula): a radar's centroid in a
fragment, corrected by an increment ``delta`` of its biases, moves by
``dP(delta) = P(polar_c corrected by delta) - P(polar_c)`` where ``P`` places a
polar point on WGS84 with its height.  After the correction every radar's
cross-track coordinate ``y_g + <dP_g, n_f>`` should be the same line position
``mu_f`` in each fragment.

Default estimator ("robust"): generalised least squares on those per-radar
coordinates, each weighted by its modelled variance, the nuisance ``mu_f``
eliminated by weighted centring within the fragment (equivalent to using all
pairs D_ij with their correct covariance, without counting a radar's noise
twice), Huber-reweighted (IRLS) against bad fragments, Gauss-Newton on the
exact model.  Standard errors from the inverse normal matrix times the
residual variance factor.

Paper estimator ("paper"): ``sum_k D_k^2 (D_k - n_k.R_k)^2`` over pairs,
minimised by coordinate descent, as Bedin, Ivanov & Fedotov (2014) do.

Radars with too few fragments, or whose standard errors exceed the limits
(too little variety of geometry), come out not estimable and are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from pipeline.estimate import align as align_mod
from pipeline.estimate import observability as obs
from pipeline.estimate.model import Biases, Network

AZ_STEP_DEG = 1e-4
RANGE_STEP_M = 0.1
GAIN_STEP = 1e-6


@dataclass
class Increment:
    delta: Biases                 # increment to add to the current biases
    cov: np.ndarray               # (R*k, R*k) covariance of the parameters (NaN where not estimable)
    estimable: np.ndarray         # (R,) bool
    reason: np.ndarray            # (R,) object, why not estimable
    n_fragments: np.ndarray       # (R,) fragments the radar's estimate uses
    cost: float
    residual_rms_m: float         # RMS of the centred cross-track residuals
    variance_factor: float        # robust: weighted residual variance per degree of freedom, the factor
                                  # that scales the inverse normal matrix into `cov`; NaN for "paper"
    chi2_per_dof: float           # both: sum of (centred residual / modelled sigma)^2 per degree of freedom
    n_groups_used: int
    n_fragments_used: int
    k: int                        # parameters per radar (2, or 3 with range gain)
    g_residual: np.ndarray        # (G,) centred residual after the increment, NaN where unused
    paper_weights: tuple | None = None   # paper estimator: (sorted pair keys, D^2 weights) it froze
    geometry_judged: bool = False        # the standard errors were held against the limits

    def sigma(self, radar: int, param: int) -> float:
        i = radar * self.k + param
        return float(np.sqrt(self.cov[i, i])) if np.isfinite(self.cov[i, i]) else float("nan")


def _model(network: Network, biases: Biases, al, sel, k: int):
    """Functions of the exact model on the selected groups."""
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


def _base_weights(al, sel) -> np.ndarray:
    """1/m^2: inverse modelled variance of each selected group's cross-track coordinate."""
    # The 1 mm floor keeps a zero modelled sigma (noise-free data) from an infinite weight.
    return 1.0 / np.maximum(al.g_sigma_y[sel], 1e-3) ** 2


def _param_vectors(delta_p, ridx, k):
    d = delta_p.reshape(-1, k)[ridx]
    return d[:, 0], d[:, 1], (d[:, 2] if k == 3 else np.zeros(len(ridx)))


def _centre_in_fragments(fid, w, e, n_frag):
    """(e minus its w-weighted mean within each fragment, the fragments' total weights).

    The weighted mean is the least-squares line position mu_f: subtracting it
    eliminates the nuisance parameter of every fragment.
    """
    W_f = np.bincount(fid, weights=w, minlength=n_frag)
    e_bar = np.bincount(fid, weights=w * e, minlength=n_frag) / np.maximum(W_f, 1e-300)
    return e - e_bar[fid], W_f


def _normal_equations(fid_local, ridx, J, e, w, n_frag, n_params, k):
    """N and gradient of the centred weighted problem; centred residuals."""
    G = len(ridx)
    e_t, W_f = _centre_in_fragments(fid_local, w, e, n_frag)
    rows = np.repeat(np.arange(G), k)
    cols = (ridx[:, None] * k + np.arange(k)[None, :]).ravel()
    Js = sparse.csr_matrix((J.ravel(), (rows, cols)), shape=(G, n_params))
    Aw = sparse.csr_matrix((w, (fid_local, np.arange(G))), shape=(n_frag, G))
    J_bar = (Aw @ Js).toarray() / np.maximum(W_f, 1e-300)[:, None]
    JtW = Js.T.multiply(w[None, :]).tocsr()
    N = (JtW @ Js).toarray() - (J_bar.T * W_f[None, :]) @ J_bar
    grad = JtW @ e_t
    return N, grad, e_t, W_f


def _huber_weights(z, k):
    a = np.abs(z)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))


def _solve_robust(network, biases, al, sel, k, settings, active_params):
    """IRLS Gauss-Newton; returns (delta_p, N, e_t, w_eff, s2, cost)."""
    R = len(network)
    P = R * k
    fid = al.g_fid[sel]
    _, fid_local = np.unique(fid, return_inverse=True)
    n_frag = int(fid_local.max()) + 1 if len(fid_local) else 0
    ridx, e_fun, jac_fun = _model(network, biases, al, sel, k)
    w0 = _base_weights(al, sel)
    delta = np.zeros(P)
    rw = np.ones(len(sel))
    mask = np.zeros(P, dtype=bool)
    mask[active_params] = True
    J = None
    big_step = True
    for it in range(30):
        args = _param_vectors(delta, ridx, k)
        e = e_fun(*args)
        if big_step or J is None:
            # The model is nearly linear once the step is small: keep the Jacobian then.
            J = jac_fun(*args, e)
        w = w0 * rw
        N, grad, e_t, W_f = _normal_equations(fid_local, ridx, J, e, w, n_frag, P, k)
        # Leverage-adjusted standardised residuals drive the Huber weights.
        lev = np.clip(w / np.maximum(W_f[fid_local], 1e-300), 0.0, 0.999)
        z = e_t * np.sqrt(w0) / np.sqrt(1.0 - lev)
        rw_new = _huber_weights(z, settings.huber_k)
        Nm = N[np.ix_(mask, mask)]
        try:
            step = -np.linalg.solve(Nm, grad[mask])
        except np.linalg.LinAlgError:
            step = -np.linalg.lstsq(Nm, grad[mask], rcond=None)[0]
        delta[mask] += step
        scale = np.where(np.arange(P) % k == 0, 1.0 / settings.tol_azimuth_deg,
                         np.where(np.arange(P) % k == 1, 1.0 / settings.tol_range_m, 1e6))
        step_scaled = np.max(np.abs(step) * scale[mask], initial=0.0)
        big_step = step_scaled > 1.0
        converged = step_scaled < 0.05 and np.max(np.abs(rw_new - rw), initial=0.0) < 1e-2
        rw = rw_new
        if converged and it > 0:
            break
    args = _param_vectors(delta, ridx, k)
    e = e_fun(*args)
    w = w0 * rw
    N, _, e_t, W_f = _normal_equations(fid_local, ridx, jac_fun(*args, e), e, w, n_frag, P, k)
    dof = max(len(sel) - n_frag - int(mask.sum()), 1)
    s2 = float(np.sum(w * e_t * e_t) / dof)
    z = np.abs(e_t) * np.sqrt(w0)
    hk = settings.huber_k
    cost = float(np.sum(np.where(z <= hk, 0.5 * z * z, hk * z - 0.5 * hk * hk)))
    return delta, N, e_t, s2, cost, mask


def _pair_keys(al, ga, gb, R):
    return (al.g_fid[ga].astype(np.int64) * R + al.g_radar[ga]) * R + al.g_radar[gb]


def _solve_paper(network, biases, al, sel, k, settings, active_params, frozen=None):
    """The paper's functional by coordinate descent over pairs; sandwich covariance.

    The weights are the squared offsets D_k^2 observed before any correction
    (``frozen``: sorted pair keys and weights from the first iteration), so
    later iterations minimise the same functional instead of re-weighting by
    the shrinking residual offsets; pairs first seen later get their current D^2.
    """
    R = len(network)
    P = R * k
    fid, ga, gb = align_mod.pairs(al)
    in_sel = np.zeros(al.n_groups, dtype=bool)
    in_sel[sel] = True
    keep = in_sel[ga] & in_sel[gb]
    ga, gb = ga[keep], gb[keep]
    pos = np.full(al.n_groups, -1)
    pos[sel] = np.arange(len(sel))
    ia, ib = pos[ga], pos[gb]
    ridx, e_fun, jac_fun = _model(network, biases, al, sel, k)
    d_obs = al.g_y[ga] - al.g_y[gb]
    w = d_obs ** 2                     # the paper's weighting: the square of the observed offset
    keys = _pair_keys(al, ga, gb, R)
    if frozen is not None and len(frozen[0]):
        pos_k = np.clip(np.searchsorted(frozen[0], keys), 0, len(frozen[0]) - 1)
        hit = frozen[0][pos_k] == keys
        w = np.where(hit, frozen[1][pos_k], w)
    order_k = np.argsort(keys)
    weights_used = (keys[order_k], w[order_k])
    delta = np.zeros(P)
    mask = np.zeros(P, dtype=bool)
    mask[active_params] = True
    cols_a = ridx[ia][:, None] * k + np.arange(k)
    cols_b = ridx[ib][:, None] * k + np.arange(k)
    for _ in range(6):                 # re-linearise the exact model
        args = _param_vectors(delta, ridx, k)
        e = e_fun(*args)
        J = jac_fun(*args, e)
        r = e[ia] - e[ib]
        Jp = np.zeros((len(ia), P))
        np.add.at(Jp, (np.arange(len(ia))[:, None], cols_a), J[ia])
        np.add.at(Jp, (np.arange(len(ib))[:, None], cols_b), -J[ib])
        base = delta.copy()
        for _sweep in range(500):
            biggest = 0.0
            for p in np.flatnonzero(mask):
                col = Jp[:, p]
                den = np.sum(w * col * col)
                if den <= 0:
                    continue
                step = -np.sum(w * col * r) / den
                delta[p] += step
                r = r + col * step
                biggest = max(biggest, abs(step) / (settings.tol_azimuth_deg if p % k == 0 else settings.tol_range_m))
            if biggest < 1e-3:
                break
        if np.max(np.abs(delta - base)[mask] / np.where(np.arange(P)[mask] % k == 0, settings.tol_azimuth_deg,
                                                          settings.tol_range_m), initial=0) < 0.01:
            break
    args = _param_vectors(delta, ridx, k)
    e = e_fun(*args)
    r = e[ia] - e[ib]
    H = (Jp * w[:, None]).T @ Jp
    meat = (Jp * (w * r) [:, None]).T @ (Jp * (w * r)[:, None])
    Hm = H[np.ix_(mask, mask)]
    cov = np.full((P, P), np.nan)
    try:
        Hi = np.linalg.inv(Hm)
        cov[np.ix_(mask, mask)] = Hi @ meat[np.ix_(mask, mask)] @ Hi
    except np.linalg.LinAlgError:
        pass
    e_t, _ = _centre_in_fragments(al.g_fid[sel], _base_weights(al, sel), e, al.n_fragments)
    cost = float(np.sum(w * r * r))
    return delta, cov, e_t, cost, mask, weights_used, H


def _fit(network, biases, al, sel, k, settings, active_params, paper_weights):
    """One estimator's solve: (delta, cov, normal matrix, e_t, cost, mask, variance factor, paper weights)."""
    R = len(network)
    if settings.estimator == "paper":
        delta, cov, e_t, cost, mask, used_w, N = _solve_paper(network, biases, al, sel, k, settings,
                                                              active_params, paper_weights)
        return delta, cov, N, e_t, cost, mask, float("nan"), (paper_weights if paper_weights is not None
                                                               else used_w)
    delta, N, e_t, s2, cost, mask = _solve_robust(network, biases, al, sel, k, settings, active_params)
    cov = np.full((R * k, R * k), np.nan)
    Nm = N[np.ix_(mask, mask)]
    try:
        cond_ok = np.linalg.cond(Nm) < 1e14
        cov[np.ix_(mask, mask)] = np.linalg.inv(Nm) * max(s2, 1e-12) if cond_ok else np.nan
    except np.linalg.LinAlgError:
        pass
    return delta, cov, N, e_t, cost, mask, s2, paper_weights


def solve_increment(network: Network, biases: Biases, al, settings,
                    excluded: dict[int, str] | None = None, paper_weights=None, *,
                    judge_geometry: bool = True, final: bool = False) -> Increment:
    """Solve for the increment of all estimable radars' biases from one alignment.

    ``excluded`` maps radar index -> reason for radars already judged not
    estimable (their fragments are left out).  With ``judge_geometry`` the
    standard errors are held against the limits once the solve has
    converged (its increment below the tolerances) or on the ``final``
    iteration: the first iterations' errors, before the big biases are
    corrected, are no verdict.  The verdict is made once, on the solve with
    every candidate radar (``Increment.geometry_judged`` says it was made).
    ``paper_weights``: the paper estimator's first-iteration weights
    (``Increment.paper_weights``).

    The judging is a loop of named steps (:mod:`pipeline.estimate.observability`):
    each pass either accepts its solve or rules out at least one radar and
    solves again without it.
    """
    R = len(network)
    k = 3 if settings.estimate_range_gain else 2
    reason = np.full(R, None, dtype=object)
    for r, why in (excluded or {}).items():
        reason[r] = why
    geometry_judged = False
    for _pass in range(R + 1):           # each pass that does not return rules out a radar
        active = np.array([why is None for why in reason])
        groups = obs.usable_groups(al, active)
        if not active.any():
            break
        ruled_out = obs.judge_overlap(groups, active, settings)
        if not ruled_out:
            active_params = np.flatnonzero(np.repeat(active, k))
            delta, cov, N, e_t, cost, mask, s2, paper_weights = _fit(
                network, biases, al, groups.sel, k, settings, active_params, paper_weights)
            sig = np.sqrt(np.abs(np.diag(cov))).reshape(R, k)
            ruled_out = obs.judge_separable(sig, N, mask, active, k)
        if not ruled_out and judge_geometry and not geometry_judged and (
                final or _negligible(delta.reshape(R, k), active, settings)):
            # Judged once, on the solve with every candidate radar: leaving a
            # radar out weakens its neighbours, and re-judging them after each
            # removal would peel a network apart.
            geometry_judged = True
            ruled_out = obs.judge_geometry(sig, active, settings)
        if not ruled_out:
            return _increment(al, groups, active, reason, delta.reshape(R, k), cov, e_t, cost, s2,
                              k, paper_weights, geometry_judged)
        for r, why in ruled_out.items():
            reason[r] = why
    R_k = R * k
    return Increment(Biases.zeros(R), np.full((R_k, R_k), np.nan), np.zeros(R, bool), reason,
                     np.zeros(R, np.int64), float("nan"), float("nan"), float("nan"), float("nan"), 0, 0, k,
                     np.full(al.n_groups, np.nan))


def _negligible(d: np.ndarray, active: np.ndarray, settings) -> bool:
    """The active radars' increments (R, k) are below both tolerances: the solve has converged."""
    return bool(np.max(np.abs(d[active, 0]), initial=0.0) < settings.tol_azimuth_deg
                and np.max(np.abs(d[active, 1]), initial=0.0) < settings.tol_range_m)


def _increment(al, groups, active, reason, d, cov, e_t, cost, s2, k, paper_weights, geometry_judged):
    """The accepted solve as an Increment (zero increment for radars not estimable)."""
    R = len(active)
    sel = groups.sel
    inc = Biases(np.where(active, d[:, 0], 0.0), np.where(active, d[:, 1], 0.0),
                 np.where(active, d[:, 2], 0.0) if k == 3 else np.zeros(R))
    g_res = np.full(al.n_groups, np.nan)
    g_res[sel] = e_t
    n_frag_used = int(len(np.unique(al.g_fid[sel])))
    dof = max(len(sel) - n_frag_used - int(active.sum()) * k, 1)
    chi2 = float(np.sum(_base_weights(al, sel) * e_t ** 2) / dof)
    rms = float(np.sqrt(np.mean(e_t ** 2))) if len(e_t) else float("nan")
    return Increment(inc, cov, active.copy(), reason, groups.n_fragments, cost, rms, s2, chi2,
                     len(sel), n_frag_used, k, g_res, paper_weights, geometry_judged)
