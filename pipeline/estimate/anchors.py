"""External observations that anchor a run's estimates (ADS-B, known values).

The network alone fixes biases only relative to the sites and clock offsets
only up to a common constant.  An anchor is an independent Gaussian
observation of some of the run's parameters, made outside the fragment
alignment (e.g. by :mod:`pipeline.estimate.reference` from ADS-B positions):

* :class:`BiasAnchor`: a radar's total biases (azimuth deg, range m[, gain]),
  with their covariance; the solve adds ``(b - mean)^T cov^-1 (b - mean)``
  to its cost, ``b`` the radar's total bias after the increment;
* :class:`ClockAnchor`: a radar's absolute clock offset (its time stamp minus
  GNSS time, s); the clock stage adds it as an observation, and with any clock
  anchor the offsets are absolute (no gauge);
* :class:`HeightAnchor`: height-model parameters (names of
  :class:`pipeline.estimate.heights.HeightModel` fields) observed directly,
  e.g. from aircraft reporting both pressure altitude and a geometric height,
  or (``prior``) the settings' prior on parameters the fragments do not
  determine (:func:`pipeline.estimate.joint.setup`).

:class:`Anchors` bundles them; an empty one changes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class BiasAnchor:
    radar: int                    # radar index (Network order)
    mean: np.ndarray              # (k,) total bias: azimuth_deg, range_m[, range_gain]
    cov: np.ndarray               # (k, k) its covariance (deg, m, 1)
    n_obs: int = 0                # plots behind it


@dataclass
class ClockAnchor:
    radar: int
    offset_s: float               # radar time stamp minus GNSS time, s
    sigma_s: float
    n_obs: int = 0


@dataclass
class HeightAnchor:
    names: list[str]              # HeightModel field names
    mean: np.ndarray              # (P,) their values (units as the field names say)
    cov: np.ndarray               # (P, P)
    n_obs: int = 0
    prior: bool = False           # a prior of the settings (joint.setup), not an observation


@dataclass
class Anchors:
    bias: list[BiasAnchor] = field(default_factory=list)
    clock: list[ClockAnchor] = field(default_factory=list)
    height: list[HeightAnchor] = field(default_factory=list)
    source: str = "network"       # what they come from: "network" (none) or "adsb"

    def __bool__(self) -> bool:
        return bool(self.bias or self.clock or self.height)

    def merged(self, other: Anchors | None) -> Anchors:
        """These anchors and ``other``'s together (this source kept); neither is changed."""
        if not other:
            return Anchors(list(self.bias), list(self.clock), list(self.height), self.source)
        return Anchors(self.bias + other.bias, self.clock + other.clock, self.height + other.height, self.source)
