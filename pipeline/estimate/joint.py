"""Joint terms of the bias solve: global measurement-model parameters, per-aircraft offsets, anchors.

Entry point: :func:`setup` (once per run, from the store) builds a :class:`JointSetup`;
:func:`pipeline.estimate.solve.solve_increment` uses it.  What is solved beside
each radar's biases:

* **global parameters** (totals, like the biases; the solve estimates an
  increment on top of the values the alignment placed the plots with):
  ``refractivity_n0`` (N-units, the surface refractivity of
  :class:`pipeline.estimate.refraction.Refraction`) and, when pressure-only
  plots are in use, the uniform height-model parameters ``qnh_hpa`` (hPa),
  ``isa_deviation_k`` (K) and ``geoid_offset_m`` (m) of
  :class:`pipeline.estimate.heights.HeightModel`.  Their Jacobian columns are
  finite differences of the exact model (solve_base).  Which of them the
  fragments determine is judged once per run (:func:`select_observable`):
  by backward elimination, the candidate furthest above its standard-error
  limit is fixed until the rest are all below their limits; the fixed ones
  stay at their settings (source ``setting``).  The gradients and
  time rates of the height model are not candidates: the SQL that places the
  plots is uniform (:func:`pipeline.estimate.heights.register_sql`).
* **per-aircraft range offsets** (the SSR transponder's reply delay: the same
  slant-range offset, m, for every radar interrogating the aircraft), a
  zero-mean nuisance with prior sigma ``transponder_sigma_m``, eliminated by a
  Schur complement that is diagonal in aircraft (solve_normal).
* **anchors** (:mod:`pipeline.estimate.anchors`): Gaussian priors on radars'
  total biases and on named global parameters.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from pipeline.estimate.anchors import Anchors
from pipeline.estimate.refraction import Refraction
from pipeline.store import sqlfiles

# name: (unit, finite-difference step, settings attribute of its sigma limit)
GLOBALS = {
    "refractivity_n0": ("N-units", 1.0, "max_sigma_refractivity_n0"),
    "qnh_hpa": ("hPa", 0.1, "max_sigma_qnh_hpa"),
    "isa_deviation_k": ("K", 0.1, "max_sigma_isa_deviation_k"),
    "geoid_offset_m": ("m", 1.0, "max_sigma_geoid_offset_m"),
}
HEIGHT_GLOBALS = ("qnh_hpa", "isa_deviation_k", "geoid_offset_m")
# Below this share of the used groups' plots placed from pressure altitude the
# height model is not a candidate: its columns would be a few groups' worth.
MIN_PRESSURE_SHARE = 0.05


@dataclass
class JointSetup:
    """What a run's solves share beyond the alignment (gid order for per-group arrays)."""

    pressure_share: np.ndarray | None = None   # (G,) share of the group's plots placed from pressure altitude
    pressure_ft: np.ndarray | None = None      # (G,) mean pressure altitude of those plots, ft
    transponder_sigma_m: float = 0.0           # prior sigma of the per-aircraft range offset (0: not modelled)
    anchors: Anchors | None = None
    candidates: list[str] = field(default_factory=list)   # global parameters the settings let be estimated
    names: list[str] | None = None             # those judged observable (None: not judged yet)
    fixed_reason: dict[str, str] = field(default_factory=dict)   # why a candidate stayed fixed
    sigma_limit: dict[str, float] = field(default_factory=dict)

    def anchored_globals(self) -> set[str]:
        return {n for a in (self.anchors.height if self.anchors else []) for n in a.names}


def setup(con, network, settings, anchors: Anchors | None = None, pressure: dict | None = None) -> JointSetup:
    """The run's joint terms: candidates from the settings, pressure shares of frag_groups' groups.

    ``pressure``: :func:`group_pressure` made elsewhere (a pooled run's days); ``con`` is then not read.
    """
    share = ft = None
    cands = []
    if settings.estimate_refractivity and network.refraction is not None:
        cands.append("refractivity_n0")
    if (con is not None or pressure is not None) and (settings.estimate_height_model or anchors):
        cols = pressure if pressure is not None else group_pressure(con, settings)
        share = np.asarray(cols["pressure_share"], dtype=float)
        ft = np.nan_to_num(np.asarray(cols["pressure_ft"], dtype=float))
        n = np.asarray(cols["n_plots"], dtype=float)
        anchored = {nm for a in (anchors.height if anchors else []) for nm in a.names}
        if np.sum(share * n) >= MIN_PRESSURE_SHARE * max(np.sum(n), 1.0):
            cands += [p for p in HEIGHT_GLOBALS if (settings.estimate_height_model and p != "geoid_offset_m")
                      or p in anchored]
    if "refractivity_n0" in {nm for a in (anchors.height if anchors else []) for nm in a.names} \
            and network.refraction is not None and "refractivity_n0" not in cands:
        cands.insert(0, "refractivity_n0")
    limits = {p: float(getattr(settings, GLOBALS[p][2])) for p in GLOBALS}
    return JointSetup(share, ft, float(settings.transponder_sigma_m), anchors, cands, sigma_limit=limits)


def group_pressure(con, settings) -> dict:
    """Per group of frag_groups: n_plots, pressure_share, pressure_ft (sql/estimate/joint/group_pressure.sql)."""
    return con.execute(sqlfiles.load("estimate/joint/group_pressure"), _bind(settings)).fetchnumpy()


def _bind(settings) -> dict:
    from pipeline.estimate import align as align_mod
    return {"fragment_us": int(round(settings.fragment_s * 1e6)), **align_mod.window(settings)}


def current_values(network, names: list[str]) -> np.ndarray:
    """Totals of the global parameters ``names`` the network places plots with now."""
    out = []
    for n in names:
        if n == "refractivity_n0":
            out.append(network.refraction.n0 if network.refraction is not None else 0.0)
        else:
            out.append(float(getattr(network.height_model, n)))
    return np.array(out, dtype=float)


def apply(network, names: list[str], delta: np.ndarray) -> None:
    """Add the increment ``delta`` of the global parameters to the network's model (in place)."""
    if not len(names):
        return
    values = dict(zip(names, current_values(network, names) + np.asarray(delta, dtype=float)))
    if "refractivity_n0" in values:
        network.refraction = Refraction(float(values.pop("refractivity_n0")), network.refraction.scale_height_m)
    if values:
        network.height_model = dataclasses.replace(network.height_model,
                                                   **{k: float(v) for k, v in values.items()})


def height_shift_m(network, names: list[str], d_glob, pressure_ft, share):
    """(G,) change of the groups' heights (m) when the height parameters change by ``d_glob``."""
    changes = {n: d for n, d in zip(names, d_glob) if n in HEIGHT_GLOBALS and d != 0.0}
    if not changes or pressure_ft is None:
        return 0.0
    hm = network.height_model
    new = dataclasses.replace(hm, **{n: getattr(hm, n) + d for n, d in changes.items()})
    return share * (new.height_m(pressure_ft) - hm.height_m(pressure_ft))


def anchor_terms(anchors: Anchors | None, network, biases, k: int, names: list[str]):
    """(A, r0): the anchors' cost on the increment delta of theta is (r0 + delta)^T A (r0 + delta).

    ``A`` (P, P) the anchors' information (inverse covariance) on the
    parameters theta (R*k radar, then ``names``); ``r0`` the current totals minus
    the anchors' means where anchored, zero elsewhere.
    """
    R = len(network)
    P = R * k + len(names)
    A, r0 = np.zeros((P, P)), np.zeros(P)
    if not anchors:
        return A, r0
    cur = np.stack([biases.azimuth_deg, biases.range_m, biases.range_gain], -1)[:, :k]
    for a in anchors.bias:
        m = min(k, len(a.mean))
        idx = a.radar * k + np.arange(m)
        A[np.ix_(idx, idx)] += np.linalg.inv(np.asarray(a.cov, dtype=float)[:m, :m])
        r0[idx] = cur[a.radar, :m] - np.asarray(a.mean, dtype=float)[:m]
    values = dict(zip(names, current_values(network, names)))
    for a in anchors.height:
        keep = [i for i, n in enumerate(a.names) if n in values]
        if not keep:
            continue
        idx = np.array([R * k + names.index(a.names[i]) for i in keep])
        A[np.ix_(idx, idx)] += np.linalg.inv(np.asarray(a.cov, dtype=float)[np.ix_(keep, keep)])
        r0[idx] = [values[a.names[i]] - float(a.mean[i]) for i in keep]
    return A, r0


def select_observable(info: np.ndarray, mask_radar: np.ndarray, names: list[str], limits: dict,
                      anchored: set[str]) -> tuple[list[str], dict[str, str]]:
    """Backward elimination of the global parameters the information matrix does not determine.

    ``info`` (P, P): information of theta at the current point with every
    candidate (radar columns first, ``mask_radar`` the active ones).  Starting
    from all candidates, the marginal standard errors of the kept ones are
    read from the inverse of their sub-matrix (the others fixed); while one
    exceeds its limit, the one furthest above its limit (ratio) is fixed and
    the rest judged again.  Judging them together matters: N0 alone can look
    determined while it would only absorb a height-model error.  Anchored
    parameters are always kept.
    """
    nr = len(mask_radar)
    kept = list(range(len(names)))
    reasons = {}
    while kept:
        idx = np.r_[np.flatnonzero(mask_radar), nr + np.array(kept, dtype=int)]
        sig = _marginal_sigma(info[np.ix_(idx, idx)])[-len(kept):]
        ratio = np.array([s / limits[names[j]] if names[j] not in anchored else 0.0
                          for j, s in zip(kept, sig)])
        ratio = np.where(np.isfinite(ratio), ratio, np.inf)
        if not (ratio > 1.0).any():
            break
        worst = int(np.argmax(ratio))
        n = names[kept[worst]]
        reasons[n] = (f"not determined by the fragments (standard error {sig[worst]:.3g} {GLOBALS[n][0]} > "
                      f"{limits[n]:g} with " + (", ".join(names[j] for j in kept if j != kept[worst]) or "the biases")
                      + " also free)")
        kept.pop(worst)
    return [names[i] for i in kept], reasons


def _marginal_sigma(M: np.ndarray) -> np.ndarray:
    try:
        if not np.isfinite(M).all() or np.linalg.cond(M) > 1e14:
            return np.full(len(M), np.inf)
        return np.sqrt(np.abs(np.diag(np.linalg.inv(M))))
    except np.linalg.LinAlgError:
        return np.full(len(M), np.inf)


def aircraft_key(aircraft_id, fid: int) -> str:
    """The cluster of a fragment: its aircraft, or the fragment itself when it has no aircraft id."""
    return f"#fragment {fid}" if aircraft_id is None else str(aircraft_id)


def aircraft_index(al, sel) -> tuple[np.ndarray, int, np.ndarray]:
    """(per selected group its aircraft's local index, number of aircraft, their ids)."""
    fids = al.g_fid[sel]
    ids = np.asarray(al.f_aircraft, dtype=object)[fids]
    keys = np.array([aircraft_key(v, f) for v, f in zip(ids, fids)], dtype=object)
    if not len(keys):
        return np.zeros(0, np.int64), 0, np.zeros(0, dtype=object)
    uniq, inv = np.unique(keys, return_inverse=True)
    return inv.astype(np.int64), len(uniq), uniq
