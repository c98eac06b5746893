"""The height model of a run: ellipsoidal height of a plot from its pressure altitude.

The atmosphere is :mod:`pipeline.estimate.atmosphere` with its two parameters
varying smoothly over the zone and slowly over the window, as weather does over
an hour and a few hundred km (linear in east/north distance and in time):

    QNH(e, n, t) = qnh_hpa + qnh_gradient_east/north_hpa_per_100km * (e, n) / 100 km
                   + qnh_rate_hpa_per_h * t / 3600 s
    dT(e, n, t)  = isa_deviation_k + ... the same with K

with (e, n) metres east/north of the reference point on the local tangent plane
(an approximation of the horizontal distance that is ample for a gradient:
0.1 % at 300 km) and t seconds since the reference time; plus one geoid
undulation ``geoid_offset_m`` (WGS84 ellipsoid to geoid, m) for the zone.
Geometric heights given in the input bypass the model.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from pipeline import geodesy
from pipeline.estimate import atmosphere

PER_100KM = 1e-5                   # gradients are per 100 km; distances in m


@dataclass
class HeightModel:
    """Parameters of the atmosphere field (units in the names; gradients per 100 km)."""

    qnh_hpa: float = atmosphere.P0_HPA
    isa_deviation_k: float = 0.0
    geoid_offset_m: float = 0.0
    qnh_gradient_east_hpa_per_100km: float = 0.0
    qnh_gradient_north_hpa_per_100km: float = 0.0
    qnh_rate_hpa_per_h: float = 0.0
    isa_deviation_gradient_east_k_per_100km: float = 0.0
    isa_deviation_gradient_north_k_per_100km: float = 0.0
    isa_deviation_rate_k_per_h: float = 0.0
    ref_lat_deg: float = 0.0           # where the gradients are zero
    ref_lon_deg: float = 0.0
    ref_time_s: float = 0.0            # when the rates are zero, s since 1970 (or scenario start)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def is_uniform(self) -> bool:
        """True when neither QNH nor dT varies in space or time."""
        return not any((self.qnh_gradient_east_hpa_per_100km, self.qnh_gradient_north_hpa_per_100km,
                        self.qnh_rate_hpa_per_h, self.isa_deviation_gradient_east_k_per_100km,
                        self.isa_deviation_gradient_north_k_per_100km, self.isa_deviation_rate_k_per_h))

    def fields_at(self, lat_deg=None, lon_deg=None, time_s=None):
        """(QNH hPa, dT K) at the given places (deg) and times (s); scalars when uniform."""
        if self.is_uniform() or lat_deg is None:
            return self.qnh_hpa, self.isa_deviation_k
        x, y, z = geodesy.geodetic_to_ecef(lat_deg, lon_deg, 0.0)
        e, n, _ = geodesy.ecef_to_enu(x, y, z, self.ref_lat_deg, self.ref_lon_deg, 0.0)
        hours = (np.asarray(time_s, dtype=float) - self.ref_time_s) / 3600.0
        qnh = (self.qnh_hpa + PER_100KM * (self.qnh_gradient_east_hpa_per_100km * e
                                           + self.qnh_gradient_north_hpa_per_100km * n)
               + self.qnh_rate_hpa_per_h * hours)
        dt_k = (self.isa_deviation_k + PER_100KM * (self.isa_deviation_gradient_east_k_per_100km * e
                                                     + self.isa_deviation_gradient_north_k_per_100km * n)
                + self.isa_deviation_rate_k_per_h * hours)
        return qnh, dt_k

    def height_m(self, pressure_altitude_ft, lat_deg=None, lon_deg=None, time_s=None):
        """Ellipsoidal height (m) of plots reporting ``pressure_altitude_ft`` at (lat, lon, t)."""
        qnh, dt_k = self.fields_at(lat_deg, lon_deg, time_s)
        return atmosphere.pressure_altitude_to_height_m(pressure_altitude_ft, qnh, dt_k,
                                                        self.geoid_offset_m)

    def pressure_altitude_ft(self, height_m, lat_deg=None, lon_deg=None, time_s=None):
        """Pressure altitude (ft) an altimeter reports at ellipsoidal ``height_m`` (the inverse)."""
        qnh, dt_k = self.fields_at(lat_deg, lon_deg, time_s)
        return atmosphere.height_to_pressure_altitude_ft(height_m, qnh, dt_k, self.geoid_offset_m)


def register_sql(con, model: HeightModel | None = None) -> None:
    """Define the height macros (``sql/estimate/heights/``) on ``con`` for a uniform ``model``.

    ``pressure_height_m(ft, qnh, dT, geoid)`` and the temp ``plot_height_m(altitude_m,
    pressure_altitude_ft)`` that every plot query of the run places plots with:
    the model in SQL, so pressure-only plots are placed in the scan itself (a
    Python UDF costs ten times the alignment).  Temp objects: the read-only
    run connection only; the store's provisional macro is left as it is.
    """
    from pipeline.store import sqlfiles
    model = model or HeightModel()
    if not model.is_uniform():
        raise ValueError("the SQL height model is uniform: gradients and rates need the Python model")
    con.execute(sqlfiles.load("estimate/heights/params"),
                {"qnh_hpa": model.qnh_hpa, "isa_deviation_k": model.isa_deviation_k,
                 "geoid_offset_m": model.geoid_offset_m})
    con.execute(sqlfiles.load("estimate/heights/macro"))


def plot_heights_m(model: HeightModel, altitude_m, pressure_altitude_ft, lat_deg=None,
                   lon_deg=None, time_s=None):
    """Heights used to place plots: ``altitude_m`` where given, else the model's height.

    ``altitude_m`` NaN (NULL) marks a pressure-only plot.
    """
    alt = np.asarray(altitude_m, dtype=float)
    missing = ~np.isfinite(alt)
    if not missing.any():
        return alt
    sub = lambda v: None if v is None else np.asarray(v)[missing]
    out = alt.copy()
    out[missing] = model.height_m(np.asarray(pressure_altitude_ft, dtype=float)[missing],
                                  sub(lat_deg), sub(lon_deg), sub(time_s))
    return out
