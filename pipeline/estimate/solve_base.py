"""The solve role's interface: an estimator fits one increment of the radars' biases.

Model (exact geometry, no small-angle formula): a radar's centroid in a
fragment, corrected by an increment ``delta`` of its biases, moves by
``dP(delta) = P(polar_c corrected by delta) - P(polar_c)`` where ``P`` places a
polar point on WGS84 with its height.  After the correction every radar's
cross-track coordinate ``y_g + <dP_g, n_f>`` (metres) should be the same line
position ``mu_f`` in each fragment.

An estimator is an object with a ``name`` and ``fit(problem) -> Fit``
(:class:`Estimator`); the variants are :mod:`pipeline.estimate.solve_robust`
(weighted GLS, Huber, Gauss-Newton) and :mod:`pipeline.estimate.solve_paper`
(the paper's D^2-weighted functional).  :func:`pipeline.estimate.solve.solve_increment`
calls one and judges observability on its result.

Parameters are laid out radar by radar, ``k`` per radar: azimuth (deg),
range (m) and, with range gain, gain (dimensionless).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pipeline.estimate import joint as joint_mod
from pipeline.estimate.compute import COMPUTE_THREADS
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.solve_normal import half_slices
from pipeline.estimate.solve_part import PartModel

AZ_STEP_DEG = 1e-4
RANGE_STEP_M = 0.1
GAIN_STEP = 1e-6
GLOBAL_STEPS = {name: spec[1] for name, spec in joint_mod.GLOBALS.items()}
# The model's evaluations over this many groups or more run in COMPUTE_THREADS parts on threads.
MODEL_PARALLEL_GROUPS = 20_000
# How the model's Jacobian is formed: "analytic" (solve_jacobian) or "differences" (the
# forward differences of the releases before it, kept to check it against).
JACOBIAN = "analytic"
# What a problem makes from its groups alone, not from the alignment's values: the next
# increment's problem on the same groups takes it over (Problem.take_over).
GROUP_MADE = ("fragments", "aircraft", "layout", "fragment_keys")
KEEP_STATES = 2            # evaluations kept for their derivatives: the current point and the last trial


@dataclass
class Problem:
    """The groups one fit uses: the alignment ``al``, its selected groups ``sel``, the active parameters.

    Parameters theta: ``k`` per radar (R*k), then the global parameters
    ``global_names`` (:mod:`pipeline.estimate.joint`).  With ``joint`` and a
    positive ``transponder_sigma_m``, each aircraft's range offset is a
    nuisance eliminated inside the fit (not part of theta).
    """

    network: Network
    biases: Biases                # current biases (the increment is solved on top of them)
    al: object                    # pipeline.estimate.align.Alignment
    sel: np.ndarray               # (G,) indices of the groups used
    k: int                        # parameters per radar
    settings: object              # RunSettings
    mask: np.ndarray              # (R*k + n_global,) bool: parameters being estimated
    joint: object = None          # pipeline.estimate.joint.JointSetup, or None (biases only)
    global_names: list = field(default_factory=list)
    warm: object = None           # the previous increment's estimator state (solve_robust.RobustState), or None
    same_groups: bool = False     # the previous increment's groups are these (take_over found so)
    last: bool = True             # the run's last increment, whatever its size (else a large one is
                                  # provisional: solve_robust.PROVISIONAL_MOVE)
    origin_normal: object = None  # the normal equations at no increment under the base weights (Huber weights
                                  # all 1) when the judging of the globals built them, else None
    # What is made once per problem (its fragments, aircraft, model): the fit and the
    # increment built from it, and the judging of the globals before it, share them.
    _made: dict = field(default_factory=dict, repr=False, compare=False)

    def _once(self, name, make):
        if name not in self._made:
            self._made[name] = make()
        return self._made[name]

    def groups_made(self) -> dict:
        """What this problem made from its groups alone (GROUP_MADE), with the key they depend on."""
        return {"key": self.groups_key(), **{n: self._made[n] for n in GROUP_MADE if n in self._made}}

    def take_over(self, made: dict | None) -> bool:
        """Take over another problem's :meth:`groups_made` (the previous increment's) when its groups
        are these: the same selection of the same groups of the same fragments and aircraft.  True
        when they are (``same_groups`` says so after)."""
        self.same_groups = made is not None and same_key(made["key"], self.groups_key())
        if self.same_groups:
            self._made.update((n, made[n]) for n in GROUP_MADE if n in made and n not in self._made)
        return self.same_groups

    def groups_key(self) -> tuple:
        """What the groups of the problem are (compared by :func:`same_key`), made once."""
        return self._once("groups_key", self._groups_key)

    def _groups_key(self) -> tuple:
        al = self.al
        return (self.k, self.n_params, self.transponder_sigma_m(), al.n_fragments, self.sel, al.g_fid[self.sel],
                al.g_radar[self.sel], np.asarray(al.f_aircraft, dtype=object))

    def fragment_keys(self) -> np.ndarray:
        """(F,) :func:`pipeline.estimate.joint.fragment_keys` of every fragment of the alignment."""
        return self._once("fragment_keys", lambda: joint_mod.fragment_keys(self.al, np.arange(self.al.n_fragments)))

    def fragments(self):
        """(fid_local (G,), n_frag): each selected group's fragment numbered 0.. in fragment order."""
        return self._once("fragments", lambda: local_fragments(self.al, self.sel)[:2])

    def aircraft(self):
        """:func:`aircraft_index` of the selection."""
        return self._once("aircraft", lambda: aircraft_index(self.al, self.sel))

    def model(self):
        """:func:`model` of the problem, made once (its kept evaluations serve every caller)."""
        return self._once("model", lambda: model(self))

    def layout(self):
        """The normal equations' :class:`~pipeline.estimate.solve_normal.Layout` of the problem, made once."""
        from pipeline.estimate.solve_normal import Aircraft, Layout

        def make():
            fid_local, n_frag = self.fragments()
            index, n_air, _ = self.aircraft()
            sigma_a = self.transponder_sigma_m()
            air = Aircraft(index, n_air, 1.0 / sigma_a ** 2) if sigma_a > 0 else None
            return Layout(fid_local, self.al.g_radar[self.sel], n_frag, self.k, self.n_radar_params,
                          self.n_params, air, pool=_pool() if COMPUTE_THREADS > 1 else None)
        return self._once("layout", make)

    @property
    def n_radar_params(self) -> int:
        return len(self.network) * self.k

    @property
    def n_params(self) -> int:
        return self.n_radar_params + len(self.global_names)

    def base_weights(self) -> np.ndarray:
        """1/m^2: inverse modelled variance of each selected group's cross-track coordinate (made
        once, read-only)."""
        def make():
            # The 1 mm floor keeps a zero modelled sigma (noise-free data) from an infinite weight.
            w = 1.0 / np.maximum(self.al.g_sigma_y[self.sel], 1e-3) ** 2
            w.flags.writeable = False
            return w
        return self._once("base_weights", make)

    def param_scale(self) -> np.ndarray:
        """(P,) 1/tolerance per parameter: a step of 1 in these units is one tolerance."""
        which = np.arange(self.n_radar_params) % self.k
        s = self.settings
        radar = np.where(which == 0, 1.0 / s.tol_azimuth_deg, np.where(which == 1, 1.0 / s.tol_range_m, 1e6))
        # A global parameter's tolerance: a tenth of its step (0.1 N-unit, 0.01 hPa, 0.01 K, 0.1 m).
        glob = [10.0 / GLOBAL_STEPS[n] for n in self.global_names]
        return np.r_[radar, glob]

    def transponder_sigma_m(self) -> float:
        return float(self.joint.transponder_sigma_m) if self.joint is not None else 0.0


@dataclass
class Fit:
    """One estimator's answer for the increment; arrays over all R*k parameters."""

    delta: np.ndarray             # (P,) increment of theta, zero where not estimated
    cov: np.ndarray               # (P, P) covariance, NaN where not estimable
    normal: np.ndarray            # (P, P) normal matrix (robust) or Hessian (paper): its null space
                                  # tells which radars cannot be separated
    e_t: np.ndarray               # (G,) residuals after the increment, centred within each fragment, m
    cost: float                   # the estimator's own objective at delta
    variance_factor: float        # robust: weighted residual variance per dof; NaN for "paper"
    groups_not_finite: int = 0    # groups left out of some step: the model was not finite there
                                  # (e.g. a corrected slant range below the height difference)
    damped_steps: int = 0         # trial steps rejected (cost not lower, or groups not finite) and damped
    cov_model: np.ndarray | None = None   # robust: inverse normal matrix x variance factor (not clustered)
    aircraft_offset_m: np.ndarray | None = None   # (n_aircraft,) estimated range offsets, m (None: not modelled)
    aircraft_sigma_m: np.ndarray | None = None    # their standard errors, m
    aircraft_of_group: np.ndarray | None = None   # (G,) local aircraft index of each selected group
    rounds: int = 0               # robust: IRLS rounds the fit took
    state: object = None          # robust: what the next increment starts from (solve_robust.RobustState)


class SolverBug(RuntimeError):
    """An internal error of the solver (e.g. a non-finite normal matrix): a bug, not bad input."""


class Estimator(Protocol):
    name: str

    def fit(self, problem: Problem) -> Fit:
        """The increment of the active parameters that minimises this estimator's cost."""


def model(problem: Problem, jacobian: str | None = None):
    """Functions of the exact model on the selected groups: (ridx, e, jac, jac_global).

    ``e(d_az, d_r, d_g, d_glob=None, a=None, extra_h_m=0.0)``: cross-track coordinates (m)
    after an increment of the biases (per group, its radar's), of the global
    parameters ``d_glob`` and a per-group slant-range offset ``a`` (m, the
    aircraft's transponder offset).  The centroid's measured slant range is
    re-formed from its chord (with the network's refraction), corrected, and
    turned back into a chord with the new refractivity at the new height.
    ``jac(..., e0)``: (G, k) columns of the radar's parameters;
    ``jac_global(..., e0)``: (G, n_global).  The column of ``a`` equals that of
    the range bias.  ``jacobian`` (default :data:`JACOBIAN`): "analytic", the
    derivatives at the point ``e0`` was evaluated at, from what that
    evaluation computed (:mod:`pipeline.estimate.solve_jacobian`), or
    "differences", forward differences of ``e`` (one evaluation per column).
    """
    names, k, joint, sel, network = problem.global_names, problem.k, problem.joint, problem.sel, problem.network
    jacobian = jacobian or JACOBIAN
    ridx = problem.al.g_radar[sel]
    p_ft = joint.pressure_ft[sel] if joint is not None and joint.pressure_ft is not None else None
    p_share = joint.pressure_share[sel] if p_ft is not None else None
    p_place = joint.pressure_place[sel] if p_ft is not None and joint.pressure_place is not None else None
    # The current height model's heights: what every global column's height shift starts from.
    h_model_m = (_model_heights_m(network, p_ft, p_place)
                 if p_place is not None and any(n in joint_mod.HEIGHT_GLOBALS for n in names) else None)
    # Every evaluation places the same groups' radars: sorted by radar once,
    # and cut into parts evaluated on threads (numpy releases the GIL in its
    # loops).  Each group's value is computed alone, so the parts give the same bits.
    n_parts = COMPUTE_THREADS if len(ridx) >= MODEL_PARALLEL_GROUPS else 1
    halves = half_slices(*problem.fragments(), ridx) if n_parts == 2 else None
    if halves is not None:
        # Ordered in the normal equations' halves (solve_increment orders them so): the same parts.
        part_rows = halves
    elif len(ridx) < 2 or np.all(ridx[1:] >= ridx[:-1]):
        # Already sorted (solve_increment sorts its selection): each part a slice, gathered by copies.
        bounds = np.linspace(0, len(ridx), n_parts + 1).astype(np.int64)
        part_rows = [slice(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
    else:
        part_rows = np.array_split(network.frames.site_order(ridx), n_parts)
    normals = problem.al.normal_ecef()
    made = [(PartModel, problem, rows, None if h_model_m is None else h_model_m[rows], normals) for rows in part_rows]
    # Each part's set-up (its centroids' slant ranges, ...) on its thread too.
    parts = list(zip(part_rows, [PartModel(*m[1:]) for m in made] if n_parts == 1 else
                     [f.result() for f in [_pool().submit(*m) for m in made]]))
    for _, part in parts:
        part.origin_kept = jacobian == "analytic"
    kept: list = []        # (value, point, part states) of the last evaluations, for "analytic"

    def on_parts(method, per_part):
        """``method`` of every part on its arguments (a list per part), on threads when there are several."""
        if len(parts) == 1:
            return [getattr(parts[0][1], method)(*per_part[0])]
        return [f.result() for f in [_pool().submit(getattr(part, method), *args)
                                     for (_, part), args in zip(parts, per_part)]]

    def gather(values, width=None):
        out = np.empty(len(ridx) if width is None else (len(ridx), width))
        for (rows, _), v in zip(parts, values):
            out[rows] = v
        return out

    def e(d_az, d_r, d_g, d_glob=None, a=None, extra_h_m=0.0):
        point = (d_az, d_r, d_g, d_glob, a, extra_h_m)
        if jacobian == "analytic" and extra_h_m == 0.0:
            entry = next((x for x in kept if _same_point(x.point, point)), None)
            if entry is not None:        # evaluated there already (e.g. judging the globals at the start)
                return entry.value
        per_part = [[v if v is None or np.ndim(v) == 0 or i == 3 else np.asarray(v)[rows]
                     for i, v in enumerate(point)] for rows, _ in parts]
        results = on_parts("e", per_part)
        out = gather([v for v, _ in results])
        if jacobian == "analytic" and extra_h_m == 0.0:
            kept[:] = [_Kept(out, _copied(point), [st for _, st in results])] + kept[:KEEP_STATES - 1]
        return out

    def derivatives(d_az, d_r, d_g, e0, d_glob, a):
        """(G, k + 2): the radar columns, de/dh and de/dN0 at the point of ``e0`` (made once per point)."""
        point = (d_az, d_r, d_g, d_glob, a, 0.0)
        entry = next((x for x in kept if x.value is e0 and _same_point(x.point, point)), None)
        if entry is None:           # not the value of a kept evaluation: the point's (evaluated if not kept)
            e(d_az, d_r, d_g, d_glob, a)
            entry = next(x for x in kept if _same_point(x.point, point))
        if entry.columns is None:
            cols = gather(on_parts("derivatives", [[st] for st in entry.states]), 5)
            entry.columns = cols[:, [0, 1, 2][:k] + [3, 4]]
        return entry.columns

    def jac(d_az, d_r, d_g, e0, d_glob=None, a=None):
        if jacobian == "analytic":
            return derivatives(d_az, d_r, d_g, e0, d_glob, a)[:, :k]
        # Forward differences from the value already computed: the model is
        # smooth, and its second-order term over these steps is below 1e-6 m.
        cols = []
        for step, which in ((AZ_STEP_DEG, 0), (RANGE_STEP_M, 1), (GAIN_STEP, 2))[:k]:
            args = [d_az, d_r, d_g]
            args[which] = args[which] + step
            cols.append((e(*args, d_glob, a) - e0) / step)
        return np.stack(cols, -1)      # (G, k)

    def jac_global(d_az, d_r, d_g, e0, d_glob, a=None):
        # Height-model parameters move e only through the groups' heights: their
        # columns are de/dh times dh/dtheta of the model (joint.height_jacobian_m),
        # not one pass of the geometry each.
        heights_of = [i for i, n in enumerate(names) if n in joint_mod.HEIGHT_GLOBALS]
        dh = joint_mod.height_jacobian_m(network, names, d_glob, p_ft, p_share, p_place, heights_of,
                                         h_model_m)
        analytic = derivatives(d_az, d_r, d_g, e0, d_glob, a) if jacobian == "analytic" and names else None
        if analytic is not None:
            de_dh = analytic[:, k]
        else:
            de_dh = (e(d_az, d_r, d_g, d_glob, a, extra_h_m=1.0) - e0) if dh is not None else None
        cols = []
        for i, name in enumerate(names):
            if dh is not None and i in heights_of:
                cols.append(de_dh * dh[:, heights_of.index(i)])
            elif analytic is not None:          # the refractivity, the only other global
                cols.append(analytic[:, k + 1])
            else:
                trial = np.array(d_glob, dtype=float)
                trial[i] += GLOBAL_STEPS[name]
                cols.append((e(d_az, d_r, d_g, trial, a) - e0) / GLOBAL_STEPS[name])
        return np.stack(cols, -1) if cols else np.zeros((len(ridx), 0))

    return ridx, e, jac, jac_global


def _model_heights_m(network, pressure_ft, place):
    """(G,) the network's height model's heights (m) of pressure altitudes ``pressure_ft`` at ``place``.

    What :func:`pipeline.estimate.joint.height_shift_m` shifts from, made once per solve.
    """
    from pipeline.estimate import heights
    hm = network.height_model
    with np.errstate(invalid="ignore"):      # groups without pressure-only plots: not moved by the shift
        return heights.polar_height_m(hm, heights.site_terms(hm, network), pressure_ft,
                                      place[:, 0].astype(np.int64), place[:, 1], place[:, 2], place[:, 3])


_POOL: dict = {}


def _pool() -> ThreadPoolExecutor:
    """The model's threads, made on first use in each process (a forked child makes its own)."""
    pid = os.getpid()
    if pid not in _POOL:
        _POOL.clear()
        _POOL[pid] = ThreadPoolExecutor(max_workers=COMPUTE_THREADS, thread_name_prefix="radalign-model")
    return _POOL[pid]


@dataclass
class _Kept:
    """One evaluation of the model kept for its derivatives: its value, its point, its parts' states."""

    value: np.ndarray
    point: tuple
    states: list
    columns: np.ndarray | None = None


def _copied(point):
    return tuple(np.array(v, dtype=float) if isinstance(v, np.ndarray) else v for v in point)


def _same_point(a, b) -> bool:
    """Two model arguments (d_az, d_r, d_g, d_glob, a, extra_h_m) with the same values."""
    for x, y in zip(a, b):
        if (x is None) != (y is None):
            return False
        if x is not None and not (np.shape(x) == np.shape(y) and np.array_equal(x, y)):
            return False
    return True


def same_key(a: tuple, b: tuple) -> bool:
    """Two :meth:`Problem.groups_key` the same, array by array."""
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            if not (x is y or (x.shape == y.shape and np.array_equal(x, y))):
                return False
        elif x != y:
            return False
    return len(a) == len(b)


def local_fragments(al, sel):
    """(fid_local (G,), n_frag, first (n_frag,)) of the selected groups ``sel``.

    Each group's fragment numbered 0.. in fragment order (what ``np.unique``'s
    inverse gives, by a count over the fragments instead of a sort) and the
    position in ``sel`` of each fragment's first group.
    """
    fids = al.g_fid[sel]
    seen = np.bincount(fids, minlength=al.n_fragments) > 0
    fid_local = (np.cumsum(seen) - 1)[fids]
    n_frag = int(np.count_nonzero(seen))
    first = np.empty(n_frag, np.int64)
    first[fid_local[::-1]] = np.arange(len(fids) - 1, -1, -1)    # the last write is the first group
    return fid_local, n_frag, first


def aircraft_index(al, sel):
    """:func:`pipeline.estimate.joint.aircraft_index` of (``al``, ``sel``), by fragment.

    A fragment's groups share its aircraft: the keys are made for one group
    of each fragment, and the groups take their fragment's index.
    """
    sel = np.asarray(sel)
    fid_local, _, first = local_fragments(al, sel)
    index, n, ids = joint_mod.aircraft_index(al, sel[first])
    return (index[fid_local] if len(sel) else index), n, ids


def param_vectors(delta_p, ridx, k):
    """Per group (d_az, d_r, d_g) of its radar from the flat parameter vector."""
    # Column by column: contiguous per-group arrays (a row gather leaves strided columns).
    d = delta_p.reshape(-1, k)
    return tuple(np.take(d[:, i], ridx) if i < k else np.zeros(len(ridx)) for i in range(3))


def centre_in_fragments(fid, w, e, n_frag):
    """(e minus its w-weighted mean within each fragment, the fragments' total weights).

    The weighted mean is the least-squares line position mu_f: subtracting it
    eliminates the nuisance parameter of every fragment.
    """
    W_f = np.bincount(fid, weights=w, minlength=n_frag)
    e_bar = np.bincount(fid, weights=w * e, minlength=n_frag) / np.maximum(W_f, 1e-300)
    return e - e_bar[fid], W_f
