"""Joint terms of the bias solve: global measurement-model parameters, per-aircraft offsets, anchors.

Entry point: :func:`setup` (once per run, from the store) builds a :class:`JointSetup`;
:func:`pipeline.estimate.solve.solve_increment` uses it.  What is solved beside
each radar's biases:

* **global parameters** (totals, like the biases; the solve estimates an
  increment on top of the values the alignment placed the plots with):
  ``refractivity_n0`` (N-units, the surface refractivity of
  :class:`pipeline.estimate.refraction.Refraction`) and, when pressure-only
  plots are in use, the height-model parameters of
  :class:`pipeline.estimate.heights.HeightModel`: ``qnh_hpa`` (hPa),
  ``isa_deviation_k`` (K), ``geoid_offset_m`` (m) at the reference point and
  time (the centre of the run's pressure-only plots and their mean time, set
  here), their east/north gradients (per 100 km) and rates (per hour).  Their
  Jacobian columns are finite differences of the exact model (solve_base,
  through :func:`height_shift_m`, which moves each group's height at its
  place and time).  Which of them the fragments determine is judged once per
  run (:func:`judge`): by backward elimination on the data's information,
  the candidate furthest above its standard-error limit is set aside until
  the rest are all below their limits.
* **priors**: a parameter set aside is not fixed: it stays in the solve held
  near its setting by a Gaussian prior of its ``*_prior_sigma_*`` setting
  (source ``prior``), so that the biases' standard errors include what it
  can do to them; with a prior sigma of 0 it is fixed at its setting (source
  ``setting``).  Parameters the settings do not let be estimated
  (``estimate_refractivity``, ``estimate_height_model`` false) are known
  values: fixed, unless an anchor observes them.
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

from pipeline.estimate.anchors import Anchors, HeightAnchor
from pipeline.estimate.refraction import Refraction
from pipeline.store import sqlfiles

# name: (unit, finite-difference step, settings attribute of its sigma limit, of its prior sigma)
GLOBALS = {
    "refractivity_n0": ("N-units", 1.0, "max_sigma_refractivity_n0", "refractivity_prior_sigma_n0"),
    "qnh_hpa": ("hPa", 0.1, "max_sigma_qnh_hpa", "qnh_prior_sigma_hpa"),
    "isa_deviation_k": ("K", 0.1, "max_sigma_isa_deviation_k", "isa_deviation_prior_sigma_k"),
    "geoid_offset_m": ("m", 1.0, "max_sigma_geoid_offset_m", "geoid_offset_prior_sigma_m"),
    "qnh_gradient_east_hpa_per_100km": ("hPa/100 km", 0.1, "max_sigma_qnh_gradient_hpa_per_100km",
                                        "qnh_gradient_prior_sigma_hpa_per_100km"),
    "qnh_gradient_north_hpa_per_100km": ("hPa/100 km", 0.1, "max_sigma_qnh_gradient_hpa_per_100km",
                                         "qnh_gradient_prior_sigma_hpa_per_100km"),
    "qnh_rate_hpa_per_h": ("hPa/h", 0.1, "max_sigma_qnh_rate_hpa_per_h", "qnh_rate_prior_sigma_hpa_per_h"),
    "isa_deviation_gradient_east_k_per_100km": ("K/100 km", 0.1, "max_sigma_isa_deviation_gradient_k_per_100km",
                                                "isa_deviation_gradient_prior_sigma_k_per_100km"),
    "isa_deviation_gradient_north_k_per_100km": ("K/100 km", 0.1, "max_sigma_isa_deviation_gradient_k_per_100km",
                                                 "isa_deviation_gradient_prior_sigma_k_per_100km"),
    "isa_deviation_rate_k_per_h": ("K/h", 0.1, "max_sigma_isa_deviation_rate_k_per_h",
                                   "isa_deviation_rate_prior_sigma_k_per_h"),
}
HEIGHT_GLOBALS = tuple(n for n in GLOBALS if n != "refractivity_n0")
# Below this share of the used groups' plots placed from pressure altitude the
# height model is not a candidate: its columns would be a few groups' worth.
MIN_PRESSURE_SHARE = 0.05


@dataclass
class JointSetup:
    """What a run's solves share beyond the alignment (gid order for per-group arrays)."""

    pressure_share: np.ndarray | None = None   # (G,) share of the group's plots placed from pressure altitude
    pressure_ft: np.ndarray | None = None      # (G,) mean pressure altitude of those plots, ft
    pressure_place: np.ndarray | None = None   # (G, 4) their radar index, mean x = r sin(az), y = r cos(az)
                                               # (m, heights.polar_fields) and mean time (s since 1970)
    transponder_sigma_m: float = 0.0           # prior sigma of the per-aircraft range offset (0: not modelled)
    anchors: Anchors | None = None
    candidates: list[str] = field(default_factory=list)   # global parameters the settings let be estimated
    names: list[str] | None = None             # those judged observable (None: not judged yet)
    fixed_reason: dict[str, str] = field(default_factory=dict)   # why a candidate stayed fixed
    sigma_limit: dict[str, float] = field(default_factory=dict)
    prior_sigma: dict[str, float] = field(default_factory=dict)   # of the parameters in the solve with a prior

    def anchored_globals(self) -> set[str]:
        """Global parameters observed by an anchor (not a prior): always kept."""
        return {n for a in (self.anchors.height if self.anchors else []) if not a.prior for n in a.names}


def setup(con, network, settings, anchors: Anchors | None = None, pressure: dict | None = None) -> JointSetup:
    """The run's joint terms: candidates and priors from the settings, pressure plots of frag_groups' groups.

    With pressure-only plots, a uniform height model of ``network`` gets its
    reference point and time here (the centre of those plots, their mean
    time) and the SQL height model the radars' terms
    (:func:`pipeline.estimate.heights.register_sql`), so that its gradients
    and rates can be estimated.  ``pressure``: :func:`group_pressure` made
    elsewhere (a pooled run's days, which register their own SQL heights);
    ``con`` is then not read.
    """
    share = ft = place = None
    estimable, in_solve = set(), []
    if network.refraction is not None:
        in_solve.append("refractivity_n0")
        if settings.estimate_refractivity:
            estimable.add("refractivity_n0")
    # Not estimated by the settings: known values (exact), unless an anchor observes them.
    anchored = {nm for a in (anchors.height if anchors else []) for nm in a.names}
    if (con is not None or pressure is not None) and network.height_model is not None:
        # From the store, the figures of every group first (numbers only, a
        # quarter of the cost of all columns), the rest only when it is used.
        cols = pressure if pressure is not None else \
            con.execute(sqlfiles.load("estimate/joint/group_shares")).fetchnumpy()
        share = np.asarray(cols["pressure_share"], dtype=float)
        ft = np.nan_to_num(np.asarray(cols["pressure_ft"], dtype=float))
        n = np.asarray(cols["n_plots"], dtype=float)
        if np.sum(share * n) >= MIN_PRESSURE_SHARE * max(np.sum(n), 1.0):
            place = _place(con, network, cols if pressure is not None else group_pressure(con), share * n)
            in_solve += list(HEIGHT_GLOBALS)
            if settings.estimate_height_model:
                estimable |= set(HEIGHT_GLOBALS)
    limits = {p: float(getattr(settings, GLOBALS[p][2])) for p in GLOBALS}
    prior = {p: float(getattr(settings, GLOBALS[p][3])) for p in in_solve}
    # In the solve: what may be estimated (a prior holds it where the fragments do not), what an anchor observes.
    cands = [p for p in in_solve if p in estimable or p in anchored]
    prior = {p: v for p, v in prior.items() if p in estimable and v > 0.0 and p not in anchored}
    anchors = Anchors(list(anchors.bias), list(anchors.clock), list(anchors.height), anchors.source) \
        if anchors else Anchors()
    if prior:
        names = list(prior)
        anchors.height.append(HeightAnchor(names, current_values(network, names),
                                           np.diag([prior[p] ** 2 for p in names]), prior=True))
    return JointSetup(share, ft, place, float(settings.transponder_sigma_m), anchors if anchors else None,
                      cands, sigma_limit=limits, prior_sigma=prior)


def _place(con, network, cols, weight) -> np.ndarray:
    """(G, 4) the groups' radar index, mean x, y (m) and time (s) of their pressure-only plots.

    Sets a uniform height model's reference point and time to the weighted
    centre of those plots (a non-uniform one keeps its own) and registers the
    radars' terms of the SQL height model.
    """
    from pipeline import geodesy
    from pipeline.estimate import heights
    index = network.index()
    ridx = np.array([index.get(r, -1) for r in cols["radar_id"]], dtype=np.int64)
    x, y, t = (np.nan_to_num(np.asarray(cols[c], dtype=float)) for c in ("pressure_x_m", "pressure_y_m",
                                                                          "pressure_time_s"))
    w = np.where(ridx >= 0, weight, 0.0)
    ridx = np.maximum(ridx, 0)
    hm = network.height_model
    if hm.is_uniform() and w.sum() > 0:
        lat = np.array([s.lat_deg for s in network.sites])[ridx]
        lon = np.array([s.lon_deg for s in network.sites])[ridx]
        p = np.stack(geodesy.enu_to_ecef(x, y, np.zeros_like(x), lat, lon, 0.0), -1)
        c = np.average(p, axis=0, weights=w)
        ref_lat, ref_lon, _ = geodesy.ecef_to_geodetic(*c)
        network.height_model = dataclasses.replace(hm, ref_lat_deg=float(ref_lat), ref_lon_deg=float(ref_lon),
                                                   ref_time_s=float(np.average(t, weights=w)))
    if con is not None:
        heights.register_sql(con, network.height_model, network)
    # A group without pressure-only plots has no place: the reference time keeps its fields finite.
    t = np.where(weight > 0, t, network.height_model.ref_time_s)
    return np.stack([ridx.astype(float), x, y, t], -1)


def group_pressure(con) -> dict:
    """Per group of frag_groups: n_plots, pressure_share, pressure_ft and the mean place and time of
    its pressure-only plots, as :func:`pipeline.estimate.align.form_groups` made them
    (sql/estimate/joint/group_pressure.sql; no plot is read)."""
    return con.execute(sqlfiles.load("estimate/joint/group_pressure")).fetchnumpy()


def steps_negligible(inc) -> bool:
    """The increment's global steps are below their tolerances.

    A tenth of the Jacobian step, or a twentieth of the parameter's standard
    error when that is larger: a parameter held by its prior (sigma of hPa)
    need not settle to a hundredth of a hPa.
    """
    tol = np.array([max(0.1 * GLOBALS[n][1], 0.05 * np.nan_to_num(inc.global_sigma(n))) for n in inc.global_names])
    return bool(np.all(np.abs(inc.global_delta) < tol))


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


def height_shift_m(network, names: list[str], d_glob, pressure_ft, share, place=None, current_m=None):
    """(G,) change of the groups' heights (m) when the height parameters change by ``d_glob``.

    ``place`` (G, 4): the groups' rows of :attr:`JointSetup.pressure_place`
    (radar index, x, y, time), where the gradients and rates are evaluated
    as the SQL macro does (:func:`pipeline.estimate.heights.polar_height_m`);
    None: at the reference point and time.  ``current_m`` (G,): the current
    model's heights at ``place`` (the same polar_height_m), when the caller
    keeps them for many shifts (a solve's trials); None: computed here.
    """
    from pipeline.estimate import heights
    changes = {n: d for n, d in zip(names, d_glob) if n in HEIGHT_GLOBALS and d != 0.0}
    if not changes or pressure_ft is None:
        return 0.0
    hm = network.height_model
    new = dataclasses.replace(hm, **{n: getattr(hm, n) + d for n, d in changes.items()})
    if place is None:
        return share * (new.height_m(pressure_ft) - hm.height_m(pressure_ft))
    ridx, x, y, t = place[:, 0].astype(np.int64), place[:, 1], place[:, 2], place[:, 3]
    with np.errstate(invalid="ignore"):      # groups without pressure-only plots: masked below
        h0 = (heights.polar_height_m(hm, heights.site_terms(hm, network), pressure_ft, ridx, x, y, t)
              if current_m is None else current_m)
        h1 = heights.polar_height_m(new, heights.site_terms(new, network), pressure_ft, ridx, x, y, t)
    # Groups placed by geometric heights do not move (and their fields are not needed).
    return np.where(share > 0, share * (h1 - h0), 0.0)


def height_jacobian_m(network, names: list[str], d_glob, pressure_ft, share, place, which: list[int],
                      current_m=None):
    """(G, len(which)) metres of group height per unit of the height parameters ``names[which]``.

    Forward differences of :func:`height_shift_m` at ``d_glob`` with the
    solve's steps (as its own columns would be); None when there are none or
    no pressure-only plots.  ``current_m``: as for :func:`height_shift_m`.
    """
    if not which or pressure_ft is None:
        return None
    d0 = np.asarray(d_glob, dtype=float)
    base = height_shift_m(network, names, d0, pressure_ft, share, place, current_m)
    cols = []
    for i in which:
        trial = d0.copy()
        trial[i] += GLOBALS[names[i]][1]
        cols.append((height_shift_m(network, names, trial, pressure_ft, share, place, current_m) - base)
                    / GLOBALS[names[i]][1])
    return np.stack(cols, -1) * np.ones((len(pressure_ft), 1))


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


def judge(joint: JointSetup, info: np.ndarray, mask_radar: np.ndarray) -> tuple[list[str], dict[str, str]]:
    """(global parameters in the solve, why those not estimated are not) for ``joint.candidates``.

    ``info`` (P, P): the information at the current point with every
    candidate, anchors and priors included.  The candidates the settings let
    be estimated are judged on the data (their priors taken out) by
    :func:`select_observable`; the others (observed by an anchor only) are
    kept.  A candidate set aside stays in the solve when it has a prior
    (held near its setting), else it is fixed.
    """
    names = list(joint.candidates)
    nr = len(mask_radar)
    data = np.array(info, dtype=float)
    for j, n in enumerate(names):
        if n in joint.prior_sigma:
            data[nr + j, nr + j] -= 1.0 / joint.prior_sigma[n] ** 2
    kept, reasons = select_observable(data, mask_radar, names, joint.sigma_limit, joint.anchored_globals())
    out, why = [], {}
    for n in names:
        if n not in kept:
            why[n] = reasons[n] + (f"; held at its setting within its prior sigma {joint.prior_sigma[n]:g} "
                                   f"{GLOBALS[n][0]}" if n in joint.prior_sigma else "")
        if n in kept or n in joint.prior_sigma:
            out.append(n)
    return out, why


def source_of(joint_names: list[str], fixed_reason: dict[str, str], name: str) -> str:
    """'estimated', 'prior' (in the solve, held by its prior) or 'setting' (fixed) for a global parameter."""
    if name not in joint_names:
        return "setting"
    return "prior" if name in fixed_reason else "estimated"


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


def fragment_keys(al, fids) -> np.ndarray:
    """(n,) str: :func:`aircraft_key` of fragments ``fids`` (vectorised: numpy strings, not a Python pass)."""
    fids = np.asarray(fids)
    keys = np.asarray(al.f_aircraft, dtype=object)[fids]
    none = np.equal(keys, None)
    if none.any():
        keys[none] = [aircraft_key(None, int(f)) for f in fids[none]]
    return keys.astype(str)


def aircraft_index(al, sel) -> tuple[np.ndarray, int, np.ndarray]:
    """(per selected group its aircraft's local index, number of aircraft, their ids)."""
    keys = fragment_keys(al, al.g_fid[sel])
    if not len(keys):
        return np.zeros(0, np.int64), 0, np.zeros(0, dtype=object)
    # Numpy strings sort by code point, as Python's do: the same order as before.
    uniq, inv = np.unique(keys, return_inverse=True)
    return inv.astype(np.int64).ravel(), len(uniq), uniq.astype(object)
