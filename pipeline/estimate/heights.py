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

A run places a plot from its radar's polar measurement (SQL: the temp macro
``plot_height_m(altitude_m, pressure_altitude_ft, radar_id, range_m,
azimuth_deg, time_s)``, :func:`register_sql`): its (e, n) is the radar site's
offset from the reference point plus the measured slant range along the
measured azimuth, turned into the reference's east/north axes
(:func:`site_terms`).  That is off by the difference of slant and ground range
and by the radar's biases (a few km at most): for a gradient of 1 hPa/100 km
a few hundredths of a hPa, well under a metre of height.
:func:`polar_fields` is the same in Python (the solve's Jacobian and the tests).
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
        return self.fields_at_en(e, n, time_s)

    def fields_at_en(self, east_m, north_m, time_s):
        """(QNH hPa, dT K) at (east, north) metres from the reference point and ``time_s`` (s)."""
        e, n = np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float)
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

    def height_at_m(self, pressure_altitude_ft, east_m, north_m, time_s):
        """Ellipsoidal height (m) at (east, north) m from the reference point and ``time_s`` (s)."""
        qnh, dt_k = self.fields_at_en(east_m, north_m, time_s)
        return atmosphere.pressure_altitude_to_height_m(pressure_altitude_ft, qnh, dt_k,
                                                        self.geoid_offset_m)

    def pressure_altitude_ft(self, height_m, lat_deg=None, lon_deg=None, time_s=None):
        """Pressure altitude (ft) an altimeter reports at ellipsoidal ``height_m`` (the inverse)."""
        qnh, dt_k = self.fields_at(lat_deg, lon_deg, time_s)
        return atmosphere.height_to_pressure_altitude_ft(height_m, qnh, dt_k, self.geoid_offset_m)


def site_terms(model: HeightModel, network) -> dict[str, np.ndarray]:
    """Per radar of ``network`` (index order) the coefficients that place its plots' QNH and dT.

    ``qnh_site_hpa`` / ``isa_site_k``: the gradient part at the site (hPa, K);
    ``qnh_per_x`` / ``qnh_per_y`` (hPa per m) and ``isa_per_x`` / ``isa_per_y``
    (K per m): the gradient per metre of x = r sin(az), y = r cos(az) in the
    radar's own east/north axes (turned into the reference point's: at 300 km
    their north differs by a few degrees, which would be km of place).
    """
    lat = np.array([s.lat_deg for s in network.sites], dtype=float)
    lon = np.array([s.lon_deg for s in network.sites], dtype=float)
    x, y, z = geodesy.geodetic_to_ecef(lat, lon, 0.0)
    e0, n0, _ = geodesy.ecef_to_enu(x, y, z, model.ref_lat_deg, model.ref_lon_deg, 0.0)
    ref_e, ref_n, _ = geodesy.enu_basis(model.ref_lat_deg, model.ref_lon_deg)
    site_e, site_n, _ = geodesy.enu_basis(lat, lon)
    site_e, site_n = np.atleast_2d(site_e), np.atleast_2d(site_n)
    # The radar's east and north unit vectors in the reference's (east, north).
    ee, ne = site_e @ np.asarray(ref_e), site_e @ np.asarray(ref_n)
    en, nn = site_n @ np.asarray(ref_e), site_n @ np.asarray(ref_n)
    qe, qn = PER_100KM * model.qnh_gradient_east_hpa_per_100km, PER_100KM * model.qnh_gradient_north_hpa_per_100km
    te = PER_100KM * model.isa_deviation_gradient_east_k_per_100km
    tn = PER_100KM * model.isa_deviation_gradient_north_k_per_100km
    return {"qnh_site_hpa": qe * e0 + qn * n0, "qnh_per_x": qe * ee + qn * ne, "qnh_per_y": qe * en + qn * nn,
            "isa_site_k": te * e0 + tn * n0, "isa_per_x": te * ee + tn * ne, "isa_per_y": te * en + tn * nn}


def polar_fields(model: HeightModel, terms: dict, ridx, x_m, y_m, time_s):
    """(QNH hPa, dT K) of plots of radars ``ridx`` at x = r sin(az), y = r cos(az) (m) and ``time_s``.

    ``terms``: :func:`site_terms`.  The Python twin of the SQL macro's fields.
    """
    ridx = np.asarray(ridx, dtype=np.int64)
    x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
    hours = (np.asarray(time_s, dtype=float) - model.ref_time_s) / 3600.0
    t = {k: np.asarray(v, dtype=float)[ridx] for k, v in terms.items()}
    qnh = (model.qnh_hpa + t["qnh_site_hpa"] + t["qnh_per_x"] * x + t["qnh_per_y"] * y
           + model.qnh_rate_hpa_per_h * hours)
    dt_k = (model.isa_deviation_k + t["isa_site_k"] + t["isa_per_x"] * x + t["isa_per_y"] * y
            + model.isa_deviation_rate_k_per_h * hours)
    return qnh, dt_k


def polar_height_m(model: HeightModel, terms: dict, pressure_altitude_ft, ridx, x_m, y_m, time_s):
    """Ellipsoidal height (m) of pressure-only plots placed as the SQL macro places them."""
    qnh, dt_k = polar_fields(model, terms, ridx, x_m, y_m, time_s)
    return atmosphere.pressure_altitude_to_height_m(pressure_altitude_ft, qnh, dt_k, model.geoid_offset_m)


def register_sql(con, model: HeightModel | None = None, network=None) -> None:
    """Define the height macros (``sql/estimate/heights/``) on ``con`` for ``model``.

    ``pressure_height_m(ft, qnh, dT, geoid)`` and the temp ``plot_height_m``
    that every plot query of the run places plots with: the model in SQL, so
    pressure-only plots are placed in the scan itself (a Python UDF costs ten
    times the alignment).  ``plot_height_m(altitude_m, pressure_altitude_ft,
    radar_id, range_m, azimuth_deg, time_s)`` places a plot where its radar saw
    it (``site``: the radar's row of ``height_model_sites``), with the
    gradients and rates of ``model`` (its radars' terms from
    ``network``, :func:`site_terms`, in the temp table ``height_model_sites`` that
    the plot query joins); the two-argument form gives the model's
    height at its reference point and time.  A model with gradients or rates
    needs ``network``.  Temp objects: the read-only run connection only; the
    store's provisional macro is left as it is.
    """
    from pipeline.store import sqlfiles
    model = model or HeightModel()
    if network is None and not model.is_uniform():
        raise ValueError("a height model with gradients or rates needs the radar network to place plots")
    con.execute(sqlfiles.load("estimate/heights/params"),
                {"qnh_hpa": model.qnh_hpa, "isa_deviation_k": model.isa_deviation_k,
                 "geoid_offset_m": model.geoid_offset_m})
    terms = site_terms(model, network) if network is not None else {k: [] for k in SITE_TERMS}
    con.execute(sqlfiles.load("estimate/heights/sites"),
                {"radar_ids": list(network.radar_ids) if network is not None else [],
                 "qnh_hpa": [model.qnh_hpa + float(v) for v in terms["qnh_site_hpa"]],
                 "isa_deviation_k": [model.isa_deviation_k + float(v) for v in terms["isa_site_k"]],
                 **{k: [float(v) for v in terms[k]] for k in ("qnh_per_x", "qnh_per_y", "isa_per_x", "isa_per_y")},
                 "qnh_rate_hpa_per_s": model.qnh_rate_hpa_per_h / 3600.0,
                 "isa_deviation_rate_k_per_s": model.isa_deviation_rate_k_per_h / 3600.0,
                 "ref_time_s": model.ref_time_s, "geoid_offset_m": model.geoid_offset_m})
    con.execute(sqlfiles.load("estimate/heights/macro"))


SITE_TERMS = ("qnh_site_hpa", "qnh_per_x", "qnh_per_y", "isa_site_k", "isa_per_x", "isa_per_y")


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
