"""The paper's estimator ("paper"): ``sum_k D_k^2 (D_k - n_k.R_k)^2`` over fragment pairs.

Minimised by coordinate descent, as Bedin, Ivanov & Fedotov (2014) do, on the
exact model re-linearised a few times; sandwich covariance.  It weights a
pair by the square of its observed offset, so fragments with small offsets
count for almost nothing: kept to reproduce the paper, not as the default.
A pair with a group whose model is not finite at the current point is left
out of that linearisation and counted (``Fit.groups_not_finite``).
"""
from __future__ import annotations

import numpy as np

from pipeline.estimate import align as align_mod
from pipeline.estimate.solve_base import Fit, Problem, centre_in_fragments, model, param_vectors


def _pair_keys(al, ga, gb, R):
    return (al.g_fid[ga].astype(np.int64) * R + al.g_radar[ga]) * R + al.g_radar[gb]


class PaperD2:
    """The paper's D^2-weighted functional.

    The weights are the squared offsets D_k^2 observed before any correction:
    ``frozen`` (sorted pair keys and weights) holds those of the first fit, so
    later iterations minimise the same functional instead of re-weighting by
    the shrinking residual offsets; pairs first seen later get their current D^2.
    """

    name = "paper"

    def __init__(self, frozen=None):
        self.frozen = frozen

    def _weights(self, al, ga, gb, R):
        d_obs = al.g_y[ga] - al.g_y[gb]
        w = d_obs ** 2                     # the paper's weighting: the square of the observed offset
        keys = _pair_keys(al, ga, gb, R)
        if self.frozen is not None and len(self.frozen[0]):
            pos_k = np.clip(np.searchsorted(self.frozen[0], keys), 0, len(self.frozen[0]) - 1)
            hit = self.frozen[0][pos_k] == keys
            w = np.where(hit, self.frozen[1][pos_k], w)
        order_k = np.argsort(keys)
        if self.frozen is None:
            self.frozen = (keys[order_k], w[order_k])
        return w

    def fit(self, problem: Problem) -> Fit:
        al, sel, k, settings, mask = problem.al, problem.sel, problem.k, problem.settings, problem.mask
        R = len(problem.network)
        P = problem.n_params
        fid, ga, gb = align_mod.pairs(al)
        in_sel = np.zeros(al.n_groups, dtype=bool)
        in_sel[sel] = True
        keep = in_sel[ga] & in_sel[gb]
        ga, gb = ga[keep], gb[keep]
        pos = np.full(al.n_groups, -1)
        pos[sel] = np.arange(len(sel))
        ia, ib = pos[ga], pos[gb]
        ridx, e_fun, jac_fun, _ = model(problem)
        w_d2 = self._weights(al, ga, gb, R)
        delta = np.zeros(P)
        left_out = np.zeros(len(sel), dtype=bool)
        cols_a = ridx[ia][:, None] * k + np.arange(k)
        cols_b = ridx[ib][:, None] * k + np.arange(k)
        for _ in range(6):                 # re-linearise the exact model
            args = param_vectors(delta, ridx, k)
            e = e_fun(*args)
            J = jac_fun(*args, e)
            w, r, J = self._finite_part(e, J, ia, ib, w_d2, left_out)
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
                    biggest = max(biggest, abs(step) / (settings.tol_azimuth_deg if p % k == 0
                                                        else settings.tol_range_m))
                if biggest < 1e-3:
                    break
            if np.max(np.abs(delta - base)[mask] / np.where(np.arange(P)[mask] % k == 0, settings.tol_azimuth_deg,
                                                              settings.tol_range_m), initial=0) < 0.01:
                break
        args = param_vectors(delta, ridx, k)
        e = e_fun(*args)
        w, r, _ = self._finite_part(e, J, ia, ib, w_d2, left_out)
        H = (Jp * w[:, None]).T @ Jp
        meat = (Jp * (w * r)[:, None]).T @ (Jp * (w * r)[:, None])
        Hm = H[np.ix_(mask, mask)]
        cov = np.full((P, P), np.nan)
        try:
            Hi = np.linalg.inv(Hm)
            cov[np.ix_(mask, mask)] = Hi @ meat[np.ix_(mask, mask)] @ Hi
        except np.linalg.LinAlgError:
            pass
        ok = np.isfinite(e)
        w0 = np.where(ok, problem.base_weights(), 0.0)
        e_t, _ = centre_in_fragments(al.g_fid[sel], w0, np.where(ok, e, 0.0), al.n_fragments)
        return Fit(delta, cov, H, np.where(ok, e_t, np.nan), float(np.sum(w * r * r)), float("nan"),
                   int(left_out.sum()))

    @staticmethod
    def _finite_part(e, J, ia, ib, w_d2, left_out):
        """(pair weights, pair residuals, Jacobian) with pairs of non-finite groups zeroed; counts them."""
        ok = np.isfinite(e) & np.isfinite(J).all(axis=1)
        left_out |= ~ok
        pair_ok = ok[ia] & ok[ib]
        r = np.where(pair_ok, e[ia] - e[ib], 0.0)
        return np.where(pair_ok, w_d2, 0.0), r, np.where(ok[:, None], J, 0.0)
