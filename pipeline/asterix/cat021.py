"""CAT021 ADS-B target reports: decoded records to the ``adsb_reports`` columns.

:func:`decode_block` is called by the decoding walk
(:mod:`pipeline.asterix.decode`) for each CAT021 data block; it decodes the
block with the lean pyasteryx specification (:mod:`pipeline.asterix.cat021_spec`)
by record layout (:mod:`pipeline.asterix.cat021_layout`: per record only the
FSPEC and the variable-length items are walked, and the record's octets are
kept with the others of its layout; no item dicts, no Python object per
value).  :func:`raw_columns` reads the fields of all records of a layout at
once with numpy and :func:`build_table` scales them into :data:`ADSB_SCHEMA`:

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

from pipeline.asterix.cat021_layout import field_values, walk_block
from pipeline.asterix.cat021_spec import cat021_spec
from pipeline.asterix.columns import _digits, _fixed_width_strings, _np, FT_M
from pipeline.asterix.dates import record_days

__all__ = ["ADSB_SCHEMA", "RawAdsb", "build_table", "decode_block", "raw_columns"]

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


@dataclass
class RawAdsb:
    """The CAT021 records kept: their octets back to back, each with its start
    and its shape (:mod:`pipeline.asterix.cat021_layout`), until
    :func:`raw_columns` reads their fields."""

    layouts: dict = field(default_factory=dict)             # FSPEC octets -> Layout
    shapes: list = field(default_factory=list)              # every Shape, by index
    octets: bytearray = field(default_factory=bytearray)
    start: array = field(default_factory=lambda: array("q"))  # per record kept, its first octet in octets
    shape: array = field(default_factory=lambda: array("i"))  # ... its shape's index
    ref: array = field(default_factory=lambda: array("d"))  # ... its chunk's time stamp, as RawRecords.ref
    records: int = 0                                        # CAT021 records seen (kept or not)


def _skip_reason(offsets: dict) -> str | None:
    """Why records with these items are not kept (None: they are)."""
    if "I021/080" not in offsets:
        return "CAT021 record without I021/080"
    if "I021/131" not in offsets and "I021/130" not in offsets:
        return "CAT021 record without a position (I021/130/131)"
    if "I021/071" not in offsets and "I021/073" not in offsets and "I021/077" not in offsets:
        return "CAT021 record without a time (I021/071/073/077)"
    return None


def decode_block(spec, payload, s: int, e: int, ref: float, raw: RawAdsb, skipped) -> bool:
    """Decode one CAT021 data block (``payload[s:e]``) into ``raw``.

    Returns False, adding nothing, when the block does not decode.
    """
    block = bytes(payload[s:e])
    records = walk_block(spec, block, raw.layouts, raw.shapes, _skip_reason)
    if records is None:
        return False
    raw.records += len(records)
    octets, start, shape_of, refs = raw.octets, raw.start, raw.shape, raw.ref
    for shape, a, b in records:
        if shape.skip is not None:
            skipped[shape.skip] += 1
            continue
        start.append(len(octets))
        octets += block[a:b]
        shape_of.append(shape.index)
        refs.append(ref)
    return True


def _field(spec, item_id: str, name: str, extent: int | None = None):
    item = spec.items[item_id]
    return next(f for f in (item.fields if extent is None else item.parts[extent].fields) if f.name == name)


def _extent_offset(spec, item_id: str, offset: int, length: int, extent: int) -> int:
    """Offset of extent ``extent`` of an extended item at (offset, length), -1 when absent."""
    parts = spec.items[item_id].parts
    start = offset + sum(p.length for p in parts[:extent])
    return start if start + parts[extent].length <= offset + length else -1


_TIME_ITEMS = (("I021/071", "time_applicability_position"), ("I021/073", "time_reception_position"),
               ("I021/077", "time_report_transmission"))


def raw_columns(raw: RawAdsb, spec) -> dict[str, np.ndarray]:
    """The raw item values of the records kept, in record order (missing
    optional values are :data:`_NONE`): ``src`` (I021/010 SAC << 8 | SIC),
    ``addr`` (I021/080), ``tod`` (071, 073 or 077, 1/128 s), ``tsrc`` (0: 071,
    1: 073, 2: 077), ``lat``/``lon`` (180/2^30 deg; I021/130 scaled up by 2^7),
    ``hgt`` (I021/140, 6.25 ft), ``fl`` (I021/145, 1/4 FL), ``nuc``/``nacp``
    (I021/090 NUCp_or_NIC and NACp), ``vn`` (I021/210 VN)."""
    n = len(raw.ref)
    out = {k: np.full(n, _NONE, dtype=np.int64) for k in
           ("src", "addr", "tod", "tsrc", "lat", "lon", "hgt", "fl", "nuc", "nacp", "vn")}
    if not n:
        return out
    octets = np.frombuffer(raw.octets, dtype=np.uint8)
    start = np.frombuffer(raw.start, dtype=np.int64)
    shape_of = np.frombuffer(raw.shape, dtype=np.int32)

    def where(offset_in) -> tuple[np.ndarray, np.ndarray]:
        """(records, their octet positions) where ``offset_in(shape)`` (-1: absent) is found."""
        table = np.array([offset_in(sh) for sh in raw.shapes], dtype=np.int64)[shape_of]
        rows = np.nonzero(table >= 0)[0]
        return rows, start[rows] + table[rows]

    def item_at(item_id, also=lambda sh: True):
        return where(lambda sh: sh.offsets[item_id][0] if item_id in sh.offsets and also(sh) else -1)

    def read(rows_pos, item_id, name, extent=None):
        rows, pos = rows_pos
        item = spec.items[item_id]
        length = item.length if extent is None else item.parts[extent].length
        return rows, field_values(octets, pos, length, _field(spec, item_id, name, extent))

    def put(key, rows_values, shift: int = 0) -> np.ndarray:
        rows, values = rows_values
        out[key][rows] = values << shift
        return rows

    at = item_at("I021/010")
    put("src", read(at, "I021/010", "SAC"), 8)
    out["src"][at[0]] |= read(at, "I021/010", "SIC")[1]
    put("addr", read(item_at("I021/080"), "I021/080", "TAddr"))
    for k, (item_id, name) in enumerate(_TIME_ITEMS):      # the first of 071, 073, 077
        earlier = [i for i, _ in _TIME_ITEMS[:k]]
        rows = put("tod", read(item_at(item_id, lambda sh: not any(i in sh.offsets for i in earlier)),
                               item_id, name))
        out["tsrc"][rows] = k
    for item_id, up in (("I021/131", 0), ("I021/130", 7)):  # 131, else 130 in 131's LSBs
        at = item_at(item_id, lambda sh: up == 0 or "I021/131" not in sh.offsets)
        put("lat", read(at, item_id, "Lat"), up)
        put("lon", read(at, item_id, "Lon"), up)
    for key, item_id, name in (("hgt", "I021/140", "geometric_height"), ("fl", "I021/145", "FL"),
                               ("vn", "I021/210", "VN")):
        put(key, read(item_at(item_id), item_id, name))
    for key, k, name in (("nuc", 0, "NUCp_or_NIC"), ("nacp", 1, "NACp")):
        at = where(lambda sh: _extent_offset(spec, "I021/090", *sh.offsets["I021/090"], k)
                   if "I021/090" in sh.offsets else -1)
        put(key, read(at, "I021/090", name, k))
    return out


def _small(values: np.ndarray, valid: np.ndarray) -> pa.Array:
    return pa.array(np.where(valid, values, 0).astype(np.int16), pa.int16(), mask=~valid)


def build_table(raw: RawAdsb, framing: str, date, skipped, stats: dict, first_stamp: float) -> pa.Table:
    """The ``adsb_reports`` columns (:data:`ADSB_SCHEMA`) of the decoded records.

    A record whose time of day is 24 h or more is dropped and counted.
    """
    col = raw_columns(raw, cat021_spec())
    tod = col["tod"]
    keep = tod < 86400 * 128
    if not keep.all():
        skipped["CAT021 time of day out of range"] += int(np.count_nonzero(~keep))
    sel = np.nonzero(keep)[0]
    tod = tod[sel]
    notes: dict = {}
    days = record_days(tod / 128.0, _np(raw.ref, np.float64)[sel], framing, date, notes, first_stamp)
    stats.update({f"CAT021 {k}": v for k, v in notes.items()})
    time_us = days * _DAY_US + (tod * 15625 + 1) // 2

    addr = col["addr"][sel]
    aircraft = _fixed_width_strings(_digits(addr, 4, 6), np.ones(len(sel), dtype=bool))
    scale = 180.0 / 2**30
    lat = col["lat"][sel] * scale
    lon = col["lon"][sel] * scale

    hgt = col["hgt"][sel]
    has_h = (hgt != _NONE) & (hgt != _GREATER_THAN_140)
    fl = col["fl"][sel]
    has_fl = fl != _NONE
    nuc = col["nuc"][sel]
    nacp = col["nacp"][sel]
    vn = col["vn"][sel]
    has_nuc, has_nacp = nuc != _NONE, nacp != _NONE
    is_nic = np.where(vn != _NONE, vn >= 1, has_nacp)
    src = col["src"][sel]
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
        _TIME_SOURCES.take(pa.array(col["tsrc"][sel].astype(np.int32))),
    ]
    return pa.Table.from_arrays(columns, schema=ADSB_SCHEMA)
