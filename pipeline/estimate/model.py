"""The radar network and its bias model (the contract's signs).

``azimuth_meas = azimuth_true + azimuth_bias_deg``;
``range_meas = range_true * (1 + range_gain) + range_bias_m``.
Correcting a plot inverts this in the radar's own polar coordinates and
re-places the plot on WGS84 with its altitude.  The range so corrected is the
radar's slant range of the aircraft: with a ``refraction`` model the
tropospheric excess is then removed to give the straight chord (so the range
bias stays the radar's, not the atmosphere's): ``range_meas = (chord +
excess(chord)) * (1 + range_gain) + range_bias_m``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.estimate.heights import HeightModel
from pipeline.estimate.refraction import Refraction, chord_and_slope_m, chord_from_slant_m
from pipeline.geodesy import SiteFrames, sin_cos
from pipeline.store.sites import Site


@dataclass
class Network:
    """The radars of a run, indexed 0..R-1 in radar_id order."""

    sites: list[Site]
    refraction: Refraction | None = None       # None: straight rays (slant range = chord)
    height_model: HeightModel | None = None    # places pressure-only plots (in SQL: plot_height_m)
    frames: SiteFrames = field(init=False)

    def __post_init__(self):
        self.frames = SiteFrames([s.lat_deg for s in self.sites], [s.lon_deg for s in self.sites],
                                 [s.height_m for s in self.sites])

    @property
    def radar_ids(self) -> list[str]:
        return [s.radar_id for s in self.sites]

    def __len__(self) -> int:
        return len(self.sites)

    def index(self) -> dict[str, int]:
        return {s.radar_id: i for i, s in enumerate(self.sites)}


@dataclass
class Biases:
    """Per-radar systematic errors, arrays of length R (radar index order)."""

    azimuth_deg: np.ndarray
    range_m: np.ndarray
    range_gain: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "Biases":
        return cls(np.zeros(n), np.zeros(n), np.zeros(n))

    def copy(self) -> "Biases":
        return Biases(self.azimuth_deg.copy(), self.range_m.copy(), self.range_gain.copy())

    def corrected_polar(self, idx, range_m, azimuth_deg):
        """True-polar estimate of measured plots of radars ``idx``."""
        rng = (np.asarray(range_m) - self.range_m[idx]) / (1.0 + self.range_gain[idx])
        az = np.mod(np.asarray(azimuth_deg) - self.azimuth_deg[idx], 360.0)
        return rng, az


# One Newton step on the elevation leaves a few micrometres of height error
# (well under a micrometre horizontally): plenty for metre-level calibration,
# and a third of the hot loop's cost saved.
HOT_LOOP_ITERATIONS = 1


def corrected_ecef(network: Network, biases: Biases, idx, range_m, azimuth_deg, alt_m, *,
                   relative: bool = False):
    """ECEF metres of measured plots after subtracting the biases.

    ``relative``: components relative to each plot's radar site.
    """
    if np.ndim(idx) == 0:
        return corrected_ecef_of_radar(network, biases, int(idx), range_m, azimuth_deg, alt_m, relative=relative)
    rng, az = biases.corrected_polar(idx, range_m, azimuth_deg)
    if network.refraction is not None:
        rng = network.refraction.chord_m(network.frames, idx, rng, az, alt_m)
    return network.frames.polar_to_ecef(idx, rng, az, alt_m, iterations=HOT_LOOP_ITERATIONS,
                                        relative=relative)


@dataclass
class PlacementState:
    """Per plot, what placing it leaves for placing it again with other biases (a step away)."""

    chord_m: np.ndarray        # straight chord (m; the corrected slant range without refraction)
    slope_per_n: np.ndarray    # d excess / d chord there, per N-unit of N0 (0 without refraction)
    sin_el_offset: np.ndarray  # what the Newton steps added to the Euler sphere's sine of elevation

    @classmethod
    def empty(cls, n: int) -> "PlacementState":
        return cls(np.empty(n), np.empty(n), np.empty(n))

    def __getitem__(self, rows: slice) -> "PlacementState":
        return PlacementState(self.chord_m[rows], self.slope_per_n[rows], self.sin_el_offset[rows])


def refractivity_n0(network: Network) -> float:
    """The network's surface refractivity N0 (N-units); 0 for straight rays."""
    return 0.0 if network.refraction is None else float(network.refraction.n0)


def corrected_ecef_of_radar(network: Network, biases: Biases, radar: int, range_m, azimuth_deg, alt_m, *,
                            relative: bool = False, state: PlacementState | None = None,
                            reference: tuple | None = None, out: np.ndarray | None = None):
    """:func:`corrected_ecef` of plots of one radar, the azimuth's sine, cosine and Euler radius made once.

    ``state`` (arrays like ``range_m``): with ``reference`` None, filled for a
    later placement of the same plots; with ``reference`` = (range_bias_m,
    range_gain, N0, azimuth_bias_deg, newton) it was filled with (and whether
    to take a Newton step), the plots are placed from it with no refraction
    integral: the chord follows the slant range, N0 and the Euler radius at
    first order (:func:`pipeline.estimate.refraction.chord_and_slope_m`) and
    the elevation starts from the sphere plus the old Newton offset, then
    with ``newton`` one Newton step, which makes it the state's new placement
    (what that costs in accuracy for given steps:
    :data:`pipeline.estimate.placement_cache.WARM_RANGE_STEP_M` and
    NEWTON_RANGE_STEP_M; with N0 0 then, it must be 0 now).  ``out`` ((3, N),
    with ``relative``): where the components are written.
    """
    frames = network.frames
    g_new = 1.0 + biases.range_gain[radar]
    # No mod 360: only the sine and cosine of the azimuth are used.
    saz, caz = sin_cos((np.asarray(azimuth_deg, dtype=float) - biases.azimuth_deg[radar]) * (np.pi / 180.0))
    radius = frames.euler_radius_m(radar, saz, caz)
    refr, n0 = network.refraction, refractivity_n0(network)
    if reference is None or reference[2] == 0.0:
        rng = (np.asarray(range_m, dtype=float) - biases.range_m[radar]) / g_new
    if reference is not None:
        if reference[2] == 0.0:
            chord = rng
        else:
            chord = _chord_from_state(frames, biases, radar, range_m, saz, caz, radius, n0, state, reference)
        if not reference[4]:
            return frames.solve_trig(radar, chord, saz, caz, radius, alt_m, 0, relative,
                                     sin_el_offset=state.sin_el_offset, out=out)
        # With a Newton step the placement is a new state (the excess's slope kept: it moves
        # 1e-8 a metre), so that the next, small steps are taken from here.
        state.chord_m[...] = chord
        return frames.solve_trig(radar, chord, saz, caz, radius, alt_m, 1, relative,
                                 sin_el_offset=state.sin_el_offset, offset_out=state.sin_el_offset, out=out)
    if n0 == 0.0:
        chord, slope = rng, 0.0
    elif state is not None:
        chord, slope = chord_and_slope_m(rng, frames.h_m[radar], alt_m, radius, n0, refr.scale_height_m)
        slope /= n0
    else:
        chord = chord_from_slant_m(rng, frames.h_m[radar], alt_m, radius, n0, refr.scale_height_m)
    if state is None:
        return frames.solve_trig(radar, chord, saz, caz, radius, alt_m, HOT_LOOP_ITERATIONS, relative, out=out)
    state.chord_m[...] = chord
    state.slope_per_n[...] = slope
    return frames.solve_trig(radar, chord, saz, caz, radius, alt_m, HOT_LOOP_ITERATIONS, relative,
                             offset_out=state.sin_el_offset, out=out)


def _chord_from_state(frames, biases: Biases, radar: int, range_m, saz, caz, radius, n0: float,
                      state: PlacementState, reference) -> np.ndarray:
    """The chords (m) of plots placed from ``state`` made with ``reference`` (N0 then not 0).

    chord = c + (s' - c - k (s - c) - N0' X_R (R' - R)) / (1 + N0' slope), k = N0' / N0,
    where s' - k s = a * range + b from the biases then and now, and X_R the excess's
    slope in the Euler radius per N-unit: the radius moves the nodes' sag u (1 - u) r^2 / 2R
    by its ratio, so X_R = (X - c X_c) / 2R for an excess X and its chord slope X_c
    (within 2e-6 m a degree of azimuth of the nodes' own sum; no per-node work).
    """
    b_old, g_old, n0_old, az_old = reference[0], 1.0 + reference[1], reference[2], reference[3]
    g_new = 1.0 + biases.range_gain[radar]
    k = n0 / n0_old
    chord = np.multiply(1.0 / g_new - k / g_old, range_m)
    chord += k * b_old / g_old - biases.range_m[radar] / g_new
    chord -= (1.0 - k) * state.chord_m
    if reference[4] and az_old != biases.azimuth_deg[radar] and n0 != 0.0:
        # R' - R exactly: the radius at the old azimuth (a step of degrees moves
        # R by kilometres, its curvature in the azimuth by tens of metres; the
        # steps taken without a Newton step, thousandths of a degree, move the
        # chord by hundredths of a millimetre: left out).
        # The old azimuth's sine and cosine: the new ones turned by the bias's step.
        turn = (biases.azimuth_deg[radar] - az_old) * (np.pi / 180.0)
        s_turn, c_turn = np.sin(turn), np.cos(turn)
        s_old, tmp = np.multiply(saz, c_turn), np.multiply(caz, s_turn)
        s_old += tmp
        c_old = np.multiply(caz, c_turn)
        np.multiply(saz, s_turn, out=tmp)
        c_old -= tmp
        step_r = frames.euler_radius_m(radar, s_old, c_old)
        per_radius = np.subtract(range_m, b_old)
        per_radius *= 1.0 / g_old                          # the old slant range
        per_radius -= state.chord_m                        # its excess, per N0
        per_radius *= 1.0 / n0_old
        tmp = np.multiply(state.chord_m, state.slope_per_n)
        per_radius -= tmp
        np.divide(per_radius, step_r, out=tmp)             # / R (the old radius), then * (R' - R)
        np.subtract(radius, step_r, out=step_r)
        tmp *= step_r
        tmp *= 0.5 * n0
        chord -= tmp
    den = np.multiply(n0, state.slope_per_n)
    den += 1.0
    chord /= den
    chord += state.chord_m
    return chord
