"""The run's measurement model from its settings: the height model and refraction.

The settings' values (``qnh_hpa``, ``isa_deviation_k``, ``geoid_offset_m``,
``refractivity_n0``, ``refractivity_scale_height_m``) are where the run starts;
with ``estimate_refractivity`` / ``estimate_height_model`` the solve then
estimates those the fragments determine (:mod:`pipeline.estimate.joint`),
else they are known values.  See :mod:`pipeline.estimate.heights` and
:mod:`pipeline.estimate.refraction`.
"""
from __future__ import annotations

import dataclasses

from pipeline.estimate.heights import HeightModel
from pipeline.estimate.refraction import Refraction
from pipeline.settings import RunSettings


def refraction_of(settings: RunSettings) -> Refraction | None:
    """The refractivity profile the run corrects slant ranges with (None: straight rays)."""
    if settings.refractivity_n0 == 0.0:
        return None
    return Refraction(settings.refractivity_n0, settings.refractivity_scale_height_m)


def height_model_of(settings: RunSettings) -> HeightModel:
    """The uniform atmosphere placing pressure-altitude plots."""
    return HeightModel(qnh_hpa=settings.qnh_hpa, isa_deviation_k=settings.isa_deviation_k,
                       geoid_offset_m=settings.geoid_offset_m)


def known_from_truth(truth: dict, base: RunSettings | None = None) -> RunSettings:
    """Settings with the measurement model a simulated world (``truth.json``) was made with.

    The uniform part of its atmosphere (QNH, dT, geoid offset; the gradients and
    drift are not settings) and its refractivity, as known values (not
    estimated: the gradients and rates then stay zero), and the spread of its
    aircraft's transponder offsets as their prior sigma (``transponder_sigma_m``,
    0 where the world has none); a world without the ``effects`` record is the paper's:
    geometric heights, straight rays, no transponder offsets.
    """
    eff = truth.get("effects", {})
    atm = eff.get("atmosphere", {}) if eff.get("pressure_altitude") else {}
    ref = eff.get("refraction", {})
    base = base or RunSettings()
    return dataclasses.replace(
        base, qnh_hpa=float(atm.get("qnh_hpa", base.qnh_hpa)),
        isa_deviation_k=float(atm.get("isa_deviation_k", base.isa_deviation_k)),
        geoid_offset_m=float(atm.get("geoid_offset_m", base.geoid_offset_m)),
        refractivity_n0=float(ref.get("n0", 0.0)),
        refractivity_scale_height_m=float(ref.get("scale_height_m", base.refractivity_scale_height_m)),
        transponder_sigma_m=float(eff.get("transponder", {}).get("sigma_m", 0.0)),
        estimate_refractivity=False, estimate_height_model=False)
