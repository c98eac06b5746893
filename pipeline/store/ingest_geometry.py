"""Ingest, the geometry: both position forms of a plot from the one it was given in.

A plot is stored with its polar form (range, azimuth at the radar's site) and
its geographic form (WGS84 lat/lon); ``plots.input_form`` says which one the
input carried.  The other is computed on WGS84 from the site at the plot's
placement height (``plot_height_m``: the geometric height, else the ISA height
of the pressure altitude).  When a site moves (``--update-sites``), the derived
form of its plots is computed again from the stored input form
(:func:`replace_at_moved_sites`).
"""
from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa

from pipeline import geodesy
from pipeline.errors import InputError
from pipeline.store import sqlfiles


def fill_position(use_polar, site_lat, site_lon, site_h, rng, az, height, lat, lon) -> pa.StructArray:
    """Arrow UDF body: both position forms for a batch of good rows.

    Where the polar form is present it places the plot (geographic values the
    file gave too are kept); otherwise polar is computed from lat/lon.  A plot
    that cannot be placed (a range shorter than the height difference) comes out
    NaN.
    """
    polar = use_polar.to_numpy(zero_copy_only=False).astype(bool)
    slat, slon, sh = (a.to_numpy(zero_copy_only=False) for a in (site_lat, site_lon, site_h))
    h = np.array(height.to_numpy(zero_copy_only=False), dtype=float)
    rng, az, lat, lon = (np.array(a.to_numpy(zero_copy_only=False), dtype=float)
                         for a in (rng, az, lat, lon))
    need = polar & (np.isnan(lat) | np.isnan(lon))
    if need.any():
        la, lo, _ = geodesy.polar_to_geodetic(slat[need], slon[need], sh[need], rng[need], az[need], h[need])
        lat[need], lon[need] = la, lo
    geo = ~polar
    if geo.any():
        r, a, _ = geodesy.geodetic_to_polar(slat[geo], slon[geo], sh[geo], lat[geo], lon[geo], h[geo])
        rng[geo], az[geo] = r, a
    lon = np.where(lon > 180.0, lon - 360.0, lon)
    return pa.StructArray.from_arrays([pa.array(rng), pa.array(az), pa.array(lat), pa.array(lon)],
                                      names=["range_m", "azimuth_deg", "lat_deg", "lon_deg"])


def register_udfs(con: duckdb.DuckDBPyConnection) -> None:
    from duckdb.sqltypes import BOOLEAN, DOUBLE
    out = duckdb.struct_type({"range_m": DOUBLE, "azimuth_deg": DOUBLE, "lat_deg": DOUBLE, "lon_deg": DOUBLE})
    con.create_function("radalign_fill_position", fill_position,
                        [BOOLEAN] + [DOUBLE] * 8, out, type="arrow", null_handling="special",
                        side_effects=False)


def replace_at_moved_sites(con: duckdb.DuckDBPyConnection, radar_ids: list[str], sites_path) -> int:
    """Recompute the derived form of every stored plot of ``radar_ids`` from the (new) stored site.

    Runs in the caller's transaction, after the sites rows were replaced; an
    InputError (naming the radar) leaves the caller to roll everything back.
    Returns the number of plots re-placed.
    """
    if not radar_ids:
        return 0
    unknown = con.execute(sqlfiles.load("store/ingest/unknown_input_form"), {"radars": radar_ids}).fetchall()
    if unknown:
        radar, n, files = unknown[0]
        raise InputError(
            f"{sites_path}: radar '{radar}' moved, but {n} of its stored plots (files {files}) were "
            f"ingested before radalign recorded each plot's input form, so which form to recompute is "
            f"unknown: load them again into a new database with the new site; nothing was changed")
    n = con.execute(sqlfiles.load("store/ingest/replace_at_sites"), {"radars": radar_ids}).fetchall()[0][0]
    bad = con.execute(sqlfiles.load("store/ingest/unplaced"), {"radars": radar_ids}).fetchall()
    if bad:
        radar, count = bad[0]
        raise InputError(f"{sites_path}: radar '{radar}': {count} stored plots cannot be placed from the new "
                         f"site (slant range shorter than the height difference); nothing was changed")
    return n
