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
from pipeline.estimate.refraction import Refraction
from pipeline.geodesy import SiteFrames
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
    rng, az = biases.corrected_polar(idx, range_m, azimuth_deg)
    if network.refraction is not None:
        rng = network.refraction.chord_m(network.frames, idx, rng, az, alt_m)
    return network.frames.polar_to_ecef(idx, rng, az, alt_m, iterations=HOT_LOOP_ITERATIONS,
                                        relative=relative)
