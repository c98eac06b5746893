"""The alignment's plots kept in memory, and when a pass may place them from the last placement's state.

:class:`KeptPlots` holds the plots of frag_groups (made by
:func:`pipeline.estimate.align_plots.kept_plots`), ordered by radar, then
group, and the per-plot :class:`pipeline.estimate.model.PlacementState` of
the last full placement of each radar's plots; :meth:`KeptPlots.plan`
decides per radar, from how far its biases moved since, whether a pass places
them anew or from that state (with or without a Newton step).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from pipeline.estimate.model import Biases, Network, PlacementState, corrected_ecef_of_radar, refractivity_n0

# The placement state (chord, excess slope, elevation offset), kept when it fits beside them.
STATE_BYTES_PER_PLOT = 3 * 8
# A later pass places a radar's kept plots from the last full placement (no
# refraction integral) when its biases moved less than this since.
# Within WARM_*, with no Newton step either: what the plots then move from
# where a full placement puts them grows linearly with the steps (the
# elevation's Newton offset follows range and azimuth at first order): 0.04
# mm a 0.001 deg step and 0.012 mm a metre at 12-radar coverage
# (tests/estimate/test_align_fast.py holds it), so at most ~0.35 mm at these
# limits.  The iterations after the second move the biases by thousandths of
# a degree and metres.
WARM_AZIMUTH_STEP_DEG = 0.005
WARM_RANGE_STEP_M = 10.0
# Within NEWTON_*, with one Newton step from the old offset (the elevation as
# exact as a full placement's): what is left is the chord's, second order in
# its move and about proportional to N0 (0 without refraction): 0.19 mm a
# 400 m move at N0 = 315, 0.21 mm a kilometre at 30, up to 0.45 mm with 6 deg
# of azimuth besides (latitudes 0-75 deg).  So the range limit is
# NEWTON_RANGE_STEP_M at NEWTON_REFERENCE_N0, scaled by
# sqrt(NEWTON_REFERENCE_N0 / max(|N0|, 30)).  A second pass moves the biases
# by the injected ones (tenths of a degree to degrees, tens of metres to a kilometre).
NEWTON_AZIMUTH_STEP_DEG = 6.0
NEWTON_RANGE_STEP_M = 350.0
NEWTON_REFERENCE_N0 = 315.0
_NEWTON_N0_FLOOR = 30.0
# The excess of a 450 km chord grazing the sea is ~70 m at N0 = 315: what a
# step of N0 (estimated each iteration) moves a chord by, at most, per N-unit.
EXCESS_PER_N_UNIT_M = 0.3


@dataclass
class KeptPlots:
    """The plots of frag_groups for one set of bind parameters, ordered by radar, then gid.

    ``state``: what the last full placement of each radar's plots left
    (:class:`pipeline.estimate.model.PlacementState`), ``placed_with`` the
    (azimuth bias, range bias, range gain, N0, site frames, scale height) it was made with, per radar
    (None: none yet, or being replaced).
    """

    params: dict
    gid: np.ndarray            # int32
    range_m: np.ndarray
    azimuth_deg: np.ndarray
    height_m: np.ndarray
    time_s: np.ndarray         # s since 1970, the radar's own clock
    radar_start: np.ndarray    # (R + 1,) first row of each radar's plots, then the row count
    state: PlacementState | None = None
    placed_with: list = field(default_factory=list)
    stateful: bool = True      # False: no memory for the state, every pass places the plots anew
    starts: dict = field(default_factory=dict)      # block's first row -> its run_starts

    def slices(self, rows: int) -> Iterator[tuple[int, slice]]:
        """(radar, rows) of every block of at most ``rows`` plots, each one radar's."""
        for radar in range(len(self.radar_start) - 1):
            for lo in range(int(self.radar_start[radar]), int(self.radar_start[radar + 1]), rows):
                yield radar, slice(lo, min(lo + rows, int(self.radar_start[radar + 1])))

    def blocks(self, rows: int) -> Iterator[tuple]:
        for radar, s in self.slices(rows):
            yield (self.gid[s], radar, self.range_m[s], self.azimuth_deg[s], self.height_m[s], self.time_s[s])

    def plan(self, network: Network, biases: Biases) -> list:
        """Per radar: (range bias, gain, N0, azimuth bias, newton) to place its plots from ``state`` with, or None: anew.

        From the state when, since it was made, the azimuth bias moved less
        than WARM_AZIMUTH_STEP_DEG and the chords less than WARM_RANGE_STEP_M
        (the slant range at any of its plots' ranges, and N0's step times
        EXCESS_PER_N_UNIT_M), or with a Newton step (``newton`` True) within
        the NEWTON_* limits, with the same sites and scale height.  The
        radars placed anew or with a Newton step (which makes a new state) are
        marked as having no state until :meth:`commit`.
        """
        n = len(self.radar_start) - 1
        if not self.stateful:
            return [None] * n
        if self.state is None:
            self.state = PlacementState.empty(len(self.gid))
            self.placed_with = [None] * n
        n0 = refractivity_n0(network)
        scale = None if n0 == 0.0 else network.refraction.scale_height_m
        newton_range_m = NEWTON_RANGE_STEP_M * np.sqrt(NEWTON_REFERENCE_N0 / max(abs(n0), _NEWTON_N0_FLOOR))
        plan = []
        for r in range(n):
            old = self.placed_with[r]
            warm = None
            if old is not None and old[4] is network.frames and (old[3] == 0.0 or old[5] == scale) \
                    and (old[3] != 0.0 or n0 == 0.0):
                g_new, g_old = 1.0 + biases.range_gain[r], 1.0 + old[2]
                top = self.max_range_m(r)
                step = max(abs(old[1] / g_old - biases.range_m[r] / g_new),
                           abs((top - biases.range_m[r]) / g_new - (top - old[1]) / g_old))
                step += abs(n0 - old[3]) * EXCESS_PER_N_UNIT_M
                step_az = abs(biases.azimuth_deg[r] - old[0])
                if step_az <= WARM_AZIMUTH_STEP_DEG and step <= WARM_RANGE_STEP_M:
                    warm = (old[1], old[2], old[3], old[0], False)
                elif step_az <= NEWTON_AZIMUTH_STEP_DEG and step <= newton_range_m:
                    warm = (old[1], old[2], old[3], old[0], True)
            if warm is None or warm[4]:
                self.placed_with[r] = None
            plan.append(warm)
        return plan

    def commit(self, plan: list, network: Network, biases: Biases) -> None:
        """The radars placed anew (or with a Newton step) under ``plan`` now have state, made with ``biases``."""
        if not self.stateful:
            return
        n0 = refractivity_n0(network)
        for r, warm in enumerate(plan):
            if warm is None or warm[4]:
                self.placed_with[r] = (float(biases.azimuth_deg[r]), float(biases.range_m[r]),
                                       float(biases.range_gain[r]), n0, network.frames,
                                       None if n0 == 0.0 else network.refraction.scale_height_m)

    def max_range_m(self, radar: int) -> float:
        lo, hi = int(self.radar_start[radar]), int(self.radar_start[radar + 1])
        return float(self.range_m[lo:hi].max()) if hi > lo else 0.0

    def place(self, radar: int, rows: slice, network: Network, biases: Biases, plan: list, *,
              relative: bool = False, out: np.ndarray | None = None):
        """Corrected ECEF (m) of the kept plots ``rows`` (one radar's), as :meth:`plan` decided.

        ``out`` ((3, N), with ``relative``): where the components are written.
        """
        return corrected_ecef_of_radar(network, biases, radar, self.range_m[rows], self.azimuth_deg[rows],
                                       self.height_m[rows], relative=relative,
                                       state=None if self.state is None else self.state[rows],
                                       reference=plan[radar], out=out)

    def run_starts(self, rows: slice) -> np.ndarray:
        """First row (in ``rows``) of each group's run of plots: the same on every pass."""
        starts = self.starts.get(rows.start)
        if starts is None:
            gid = self.gid[rows]
            starts = self.starts[rows.start] = np.flatnonzero(np.r_[True, gid[1:] != gid[:-1]])
        return starts
