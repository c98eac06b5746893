"""CAT021 ADS-B target reports: decoded records to the ``adsb_reports`` columns.

:func:`decode_block` is called by the decoding walk
(:mod:`pipeline.asterix.decode`) for each CAT021 data block; it decodes the
block with the lean pyasteryx specification (:mod:`pipeline.asterix.cat021_spec`)
and appends, per record, the raw integers of the items read to typed arrays
(this is a hot path: no per-record dicts kept, no Python objects per
value).  :func:`build_table` scales them with numpy into :data:`ADSB_SCHEMA`:

* ``aircraft_id``: I021/080 target address, six upper-case hex digits (as
  plots' ``aircraft_id`` from I048/220, so the two join);
* ``time``: time of applicability of the position, I021/071, else the time
  of reception of the position, I021/073, else the time of report
  transmission, I021/077 (``time_source`` says which: ``"071"``, ``"073"``,
  ``"077"``); time of day (1/128 s) on the recording date, UTC, with the
  same roll-over rules as CAT048 (:mod:`pipeline.asterix.dates`).  ADS-B
  times are GNSS-derived UTC;
* ``lat_deg``, ``lon_deg``: WGS84, I021/131 (high resolution, 180/2^30 deg)
  else I021/130 (180/2^23 deg);
* ``geometric_altitude_m``: I021/140 x 6.25 ft x 0.3048 (height above the
  WGS84 ellipsoid); NULL without the item or at its "greater than" value
  (0x7FFF);
* ``pressure_altitude_ft``: I021/145 flight level x 100 ft (code x 25 ft);
* ``nacp``: I021/090 NACp (second extent); ``nic`` / ``nucp``: the
  NUCp_or_NIC field, a NIC when I021/210 VN >= 1 (DO-260A/B), a NUCp when
  VN = 0 (DO-260); without I021/210 it is taken as a NIC when NACp is there
  (NACp exists from DO-260A on), else as a NUCp;
* ``sac``, ``sic``: I021/010, the ground station.

A record without I021/080, without a position (I021/130/131) or without a
time (071/073/077) is skipped and counted (``"CAT021 record without
I021/080"``, ``"... without a position"``, ``"... without a time"``).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from pipeline.asterix.columns import _digits, _fixed_width_strings, _np, FT_M
from pipeline.asterix.dates import record_days

__all__ = ["ADSB_SCHEMA", "RawAdsb", "build_table", "decode_block"]

_DAY_US = 86_400_000_000
_NONE = -(2**31)                    # marks a missing value in the int arrays
_GREATER_THAN_140 = 0x7FFF          # I021/140: "geometric height greater than 204,793 ft"

ADSB_SCHEMA = pa.schema(
    [
        ("aircraft_id", pa.string()),
        ("time", pa.timestamp("us", tz="UTC")),
        ("lat_deg", pa.float64()),
        ("lon_deg", pa.float64()),
        ("geometric_altitude_m", pa.float64()),
        ("pressure_altitude_ft", pa.float64()),
        ("nacp", pa.int16()),
        ("nic", pa.int16()),
        ("nucp", pa.int16()),
        ("sac", pa.int16()),
        ("sic", pa.int16()),
        ("time_source", pa.string()),
    ]
)
_TIME_SOURCES = pa.array(["071", "073", "077"], pa.string())


def _ints() -> array:
    return array("i")


@dataclass
class RawAdsb:
    """Raw item values of the CAT021 records kept, one entry per record
    (missing optional values are :data:`_NONE`)."""

    src: array = field(default_factory=_ints)       # I021/010 SAC << 8 | SIC
    addr: array = field(default_factory=_ints)      # I021/080
    tod: array = field(default_factory=_ints)       # I021/071, 073 or 077, 1/128 s
    tsrc: array = field(default_factory=lambda: array("b"))  # 0: 071, 1: 073, 2: 077
    lat: array = field(default_factory=lambda: array("q"))   # in 180/2^30 deg (130 scaled up by 2^7)
    lon: array = field(default_factory=lambda: array("q"))
    hgt: array = field(default_factory=_ints)       # I021/140, 6.25 ft
    fl: array = field(default_factory=_ints)        # I021/145, 1/4 FL
    nuc: array = field(default_factory=_ints)       # I021/090 NUCp_or_NIC
    nacp: array = field(default_factory=_ints)      # I021/090 NACp
    vn: array = field(default_factory=_ints)        # I021/210 VN
    ref: array = field(default_factory=lambda: array("d"))  # the chunk's time stamp, as RawRecords.ref
    records: int = 0                                # CAT021 records seen (kept or not)


def decode_block(spec, payload, s: int, e: int, ref: float, raw: RawAdsb, skipped) -> bool:
    """Decode one CAT021 data block (``payload[s:e]``) into ``raw``.

    Returns False, adding nothing, when the block does not decode.
    """
    from pipeline.asterix.decode import parse_block

    messages = parse_block(spec, payload, s, e)
    if messages is None:
        return False
    none = _NONE
    for it in messages:
        raw.records += 1
        d080 = it.get("I021/080")
        if d080 is None:
            skipped["CAT021 record without I021/080"] += 1
            continue
        d = it.get("I021/131")
        if d is not None:
            lat, lon = d["Lat"], d["Lon"]
        else:
            d = it.get("I021/130")
            if d is None:
                skipped["CAT021 record without a position (I021/130/131)"] += 1
                continue
            lat, lon = d["Lat"] << 7, d["Lon"] << 7
        d = it.get("I021/071")
        if d is not None:
            tod, tsrc = d["time_applicability_position"], 0
        else:
            d = it.get("I021/073")
            if d is not None:
                tod, tsrc = d["time_reception_position"], 1
            else:
                d = it.get("I021/077")
                if d is None:
                    skipped["CAT021 record without a time (I021/071/073/077)"] += 1
                    continue
                tod, tsrc = d["time_report_transmission"], 2
        d = it.get("I021/010")
        raw.src.append(none if d is None else (d["SAC"] << 8) | d["SIC"])
        raw.addr.append(d080["TAddr"])
        raw.tod.append(tod)
        raw.tsrc.append(tsrc)
        raw.lat.append(lat)
        raw.lon.append(lon)
        d = it.get("I021/140")
        raw.hgt.append(none if d is None else d["geometric_height"])
        d = it.get("I021/145")
        raw.fl.append(none if d is None else d["FL"])
        d = it.get("I021/090")
        raw.nuc.append(none if d is None else d.get("NUCp_or_NIC", none))
        raw.nacp.append(none if d is None else d.get("NACp", none))
        d = it.get("I021/210")
        raw.vn.append(none if d is None else d["VN"])
        raw.ref.append(ref)
    return True


def _small(values: np.ndarray, valid: np.ndarray) -> pa.Array:
    return pa.array(np.where(valid, values, 0).astype(np.int16), pa.int16(), mask=~valid)


def build_table(raw: RawAdsb, framing: str, date, skipped, stats: dict, first_stamp: float) -> pa.Table:
    """The ``adsb_reports`` columns (:data:`ADSB_SCHEMA`) of the decoded records.

    A record whose time of day is 24 h or more is dropped and counted.
    """
    tod = _np(raw.tod, np.int32).astype(np.int64)
    keep = tod < 86400 * 128
    if not keep.all():
        skipped["CAT021 time of day out of range"] += int(np.count_nonzero(~keep))
    sel = np.nonzero(keep)[0]
    tod = tod[sel]
    notes: dict = {}
    days = record_days(tod / 128.0, _np(raw.ref, np.float64)[sel], framing, date, notes, first_stamp)
    stats.update({f"CAT021 {k}": v for k, v in notes.items()})
    time_us = days * _DAY_US + (tod * 15625 + 1) // 2

    addr = _np(raw.addr, np.int32)[sel]
    aircraft = _fixed_width_strings(_digits(addr, 4, 6), np.ones(len(sel), dtype=bool))
    scale = 180.0 / 2**30
    lat = _np(raw.lat, np.int64)[sel] * scale
    lon = _np(raw.lon, np.int64)[sel] * scale

    hgt = _np(raw.hgt, np.int32)[sel]
    has_h = (hgt != _NONE) & (hgt != _GREATER_THAN_140)
    fl = _np(raw.fl, np.int32)[sel]
    has_fl = fl != _NONE
    nuc = _np(raw.nuc, np.int32)[sel]
    nacp = _np(raw.nacp, np.int32)[sel]
    vn = _np(raw.vn, np.int32)[sel]
    has_nuc, has_nacp = nuc != _NONE, nacp != _NONE
    is_nic = np.where(vn != _NONE, vn >= 1, has_nacp)
    src = _np(raw.src, np.int32)[sel]
    has_src = src != _NONE
    columns = [
        aircraft,
        pa.array(time_us, pa.int64()).cast(pa.timestamp("us", tz="UTC")),
        pa.array(lat, pa.float64()),
        pa.array(lon, pa.float64()),
        pa.array(hgt * (6.25 * FT_M), pa.float64(), mask=~has_h),
        pa.array(fl * 25.0, pa.float64(), mask=~has_fl),
        _small(nacp, has_nacp),
        _small(nuc, has_nuc & is_nic),
        _small(nuc, has_nuc & ~is_nic),
        _small(src >> 8, has_src),
        _small(src & 0xFF, has_src),
        _TIME_SOURCES.take(pa.array(_np(raw.tsrc, np.int8)[sel].astype(np.int32))),
    ]
    return pa.Table.from_arrays(columns, schema=ADSB_SCHEMA)
