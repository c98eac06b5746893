"""Heights from ADS-B (issue 11 item 2): placing pressure-only plots, calibrating the height model.

Entry points:

* :func:`register` (on the run's read-only connection, after
  :func:`pipeline.estimate.heights.register_sql`): a pressure-only plot whose
  aircraft has ADS-B geometric heights on both sides of its time, at most
  ``settings.adsb_max_gap_s`` apart, is placed at the height interpolated
  linearly between them; the height model places the rest.  In SQL: the temp
  table ``adsb_plot_heights`` (ASOF joins) and a temp view ``plots`` over the
  store's table that fills those plots' ``altitude_m``
  (``sql/estimate/heights/adsb_*.sql``); temp objects only.
* :func:`fit_height_model`: the height model's parameters (QNH, ISA
  deviation and their east/north gradients and rates) fitted to the plots
  that ADS-B places: their pressure altitude against their ADS-B geometric
  height (the plot's own pressure altitude, not ADS-B's, since that is what
  the model converts; robust
  least squares, errors clustered by aircraft); :func:`height_anchor` hands
  the result to the solve as a :class:`~pipeline.estimate.anchors.HeightAnchor`.

The plot's time is the radar's clock, ADS-B's is GNSS time; the height is
taken at the plot's time stamp.  A clock offset of up to 1.5 s moves a
climbing aircraft (10-15 m/s) by up to ~20 m vertically, on climbs only;
through the slant-range geometry that is a horizontal error of (height /
ground distance) times it, a metre or two at the ranges where climbs are seen,
no more than the pressure model's own error, and level flight (most plots)
is unaffected.  So the clock offset is not applied here.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.estimate import align as align_mod
from pipeline.estimate.anchors import HeightAnchor
from pipeline.estimate.height_terms import height_derivatives
from pipeline.estimate.heights import PER_100KM, HeightModel
from pipeline.estimate.solve_normal import sandwich
from pipeline import geodesy
from pipeline.store import sqlfiles

FIT_NAMES = ("qnh_hpa", "isa_deviation_k", "qnh_gradient_east_hpa_per_100km",
             "qnh_gradient_north_hpa_per_100km", "qnh_rate_hpa_per_h",
             "isa_deviation_gradient_east_k_per_100km", "isa_deviation_gradient_north_k_per_100km",
             "isa_deviation_rate_k_per_h")
UNIFORM_NAMES = FIT_NAMES[:2]
PAIR_STRIDE = 3             # every 3rd plot of an aircraft (neighbours add little information)
MIN_PAIRS = 200
MIN_AIRCRAFT = 5
HUBER_K = 2.5


def _window_bind(settings) -> dict:
    return {**align_mod.window(settings), "max_gap_us": int(round(settings.adsb_max_gap_s * 1e6))}


def register(con, settings) -> int:
    """Place pressure-only plots at their aircraft's ADS-B height on ``con``; the number so placed.

    Nothing is made when the store has no ADS-B reports (the store's plots
    table is then read as it is).
    """
    if not con.execute("SELECT count(*) FROM adsb_reports").fetchall()[0][0]:
        return 0
    # The view takes the table's name on this connection, so both statements
    # name the store's table in full ({store_plots}: an identifier, quoted).
    store = con.execute("SELECT current_database()").fetchall()[0][0]
    table = '"' + str(store).replace('"', '""') + '".main.plots'
    con.execute(sqlfiles.load("estimate/heights/adsb_heights").replace("{store_plots}", table),
                _window_bind(settings))
    con.execute(sqlfiles.load("estimate/heights/adsb_plots_view").replace("{store_plots}", table))
    return int(con.execute("SELECT count(*) FROM adsb_plot_heights").fetchall()[0][0])


@dataclasses.dataclass
class HeightPairs:
    """ADS-B reports with both heights: the data of the height-model fit."""

    aircraft: np.ndarray            # (N,) aircraft index
    time_s: np.ndarray              # s since 1970 (GNSS)
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    pressure_altitude_ft: np.ndarray
    geometric_altitude_m: np.ndarray   # WGS84 ellipsoid

    def __len__(self) -> int:
        return len(self.time_s)


def load_pairs(con, stride: int = PAIR_STRIDE) -> HeightPairs:
    """The (plot pressure altitude, ADS-B geometric height) pairs :func:`register` made on ``con``."""
    if not con.execute("SELECT count(*) FROM duckdb_tables() WHERE temporary "
                       "AND table_name = 'adsb_plot_heights'").fetchall()[0][0]:
        return HeightPairs(*(np.zeros(0, t) for t in (np.int64,) + (float,) * 5))
    c = con.execute(sqlfiles.load("estimate/heights/adsb_height_pairs"), {"stride": int(stride)}).fetchnumpy()
    _, aircraft = np.unique(np.asarray(c["aircraft_key"], dtype=object), return_inverse=True)
    return HeightPairs(aircraft.astype(np.int64), *(np.asarray(c[k], float) for k in (
        "time_s", "lat_deg", "lon_deg", "pressure_altitude_ft", "geometric_altitude_m")))


def _with(model: HeightModel, names, values) -> HeightModel:
    return dataclasses.replace(model, **{n: float(v) for n, v in zip(names, values)})


def _spread(pairs: HeightPairs, model: HeightModel) -> tuple[float, float]:
    """Extent of the data in space (m) and time (s) about the model's reference."""
    x, y, z = geodesy.geodetic_to_ecef(pairs.lat_deg, pairs.lon_deg, 0.0)
    e, n, _ = geodesy.ecef_to_enu(x, y, z, model.ref_lat_deg, model.ref_lon_deg, 0.0)
    return float(max(np.ptp(e), np.ptp(n))), float(np.ptp(pairs.time_s))


def fit_height_model(pairs: HeightPairs, start: HeightModel, names=FIT_NAMES):
    """(model, names, cov, residual sd m): ``names`` of ``start`` fitted to the pairs.

    Gauss-Newton with a central-difference Jacobian
    (:func:`pipeline.estimate.height_terms.height_derivatives`) and Huber
    weights (scale: the MAD of the residuals); covariance clustered by aircraft (an aircraft's GNSS
    height error is common to its reports).  Gradients need the data to
    span >= 100 km, rates >= 15 min: otherwise only the uniform part is fitted.
    ``start`` gives the geoid offset and the reference point and time.
    """
    span_m, span_s = _spread(pairs, start)
    names = [n for n in names if not (("gradient" in n and span_m < 100e3) or ("rate" in n and span_s < 900))]
    x = np.array([getattr(start, n) for n in names], float)
    h = pairs.geometric_altitude_m
    args = (pairs.pressure_altitude_ft, pairs.lat_deg, pairs.lon_deg, pairs.time_s)
    model = _with(start, names, x)
    for _ in range(8):
        J = height_derivatives(model, names, *args)
        e = h - model.height_m(*args)
        scale = max(1.4826 * np.median(np.abs(e - np.median(e))), 0.5)
        w = np.minimum(1.0, HUBER_K * scale / np.maximum(np.abs(e), 1e-9))
        N = J.T @ (J * w[:, None])
        dx = np.linalg.solve(N, J.T @ (w * e))
        x = x + dx
        model = _with(model, names, x)
        if np.max(np.abs(dx)) < 1e-4:
            break
    e = h - model.height_m(*args)
    Ni = np.linalg.inv(N)
    scores = np.zeros((pairs.aircraft.max() + 1, len(names)))
    np.add.at(scores, pairs.aircraft, J * (w * e)[:, None])
    return model, names, sandwich(Ni, scores, floor_cov=Ni * scale ** 2), scale


def height_anchor(con, start: HeightModel, settings, centre_lat_deg: float,
                  centre_lon_deg: float) -> tuple[HeightAnchor | None, HeightModel | None]:
    """The ADS-B-calibrated height model as an anchor (None when too few pairs) and the model itself.

    The reference point of the gradients is (``centre_lat_deg``,
    ``centre_lon_deg``), the reference time the middle of the pairs' span
    (so that the uniform part is the window's mean atmosphere).
    """
    pairs = load_pairs(con)
    if len(pairs) < MIN_PAIRS or len(np.unique(pairs.aircraft)) < MIN_AIRCRAFT:
        return None, None
    start = dataclasses.replace(start, ref_lat_deg=centre_lat_deg, ref_lon_deg=centre_lon_deg,
                                ref_time_s=float(0.5 * (pairs.time_s.min() + pairs.time_s.max())))
    model, names, cov, _ = fit_height_model(pairs, start)
    mean = np.array([getattr(model, n) for n in names])
    return HeightAnchor(list(names), mean, cov, len(pairs)), model


def calibrated_network(con, network, settings):
    """(network, anchor): the network whose SQL height model is the ADS-B-calibrated one.

    The fitted model (with its gradients and rates about its reference point
    and time) replaces the settings' on ``con`` for the pressure-only plots that ADS-B does not place itself;
    the full fit is returned as a HeightAnchor for a solve that estimates the
    height model.  Unchanged (and None) when too few aircraft report both heights.
    """
    from pipeline.estimate import heights
    start = network.height_model or HeightModel()
    lat = float(np.mean([s.lat_deg for s in network.sites]))
    lon = float(np.mean([s.lon_deg for s in network.sites]))
    anchor, model = height_anchor(con, start, settings, lat, lon)
    if model is None:
        return network, None
    heights.register_sql(con, model, network)
    return dataclasses.replace(network, height_model=model), anchor


def uniform_part(model: HeightModel) -> HeightModel:
    """The model's QNH and ISA deviation at its reference point and time (what SQL places with)."""
    return HeightModel(qnh_hpa=model.qnh_hpa, isa_deviation_k=model.isa_deviation_k,
                       geoid_offset_m=model.geoid_offset_m)


__all__ = ["FIT_NAMES", "PER_100KM", "HeightPairs", "fit_height_model", "height_anchor", "load_pairs",
           "register", "uniform_part"]
