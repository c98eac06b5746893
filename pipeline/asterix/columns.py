"""Raw CAT048 item values to the plot-table columns (:data:`OUTPUT_SCHEMA`).

The meaning of each column is documented in :mod:`pipeline.asterix.reader`.  The
scaling, vectorised with numpy over the whole file:

* time: days (:mod:`pipeline.asterix.dates`) x 86400 s + I048/140 ToD / 128 s,
  in microseconds since 1970 UTC (the 1/128 s ticks are exact multiples of
  7.8125 us, rounded half up to the microsecond);
* ``range_m`` = RHO x 1852 / 256 (RHO in 1/256 NM);
* ``azimuth_deg`` = THETA x 360 / 2^16 (clockwise from north, the radar's
  own reference);
* ``pressure_altitude_ft`` = FL code x 25 ft (the code is in 1/4 FL): a
  pressure altitude, not a height (see :mod:`pipeline.asterix.reader`);
* ``aircraft_id``: the 24-bit Mode S address as six upper-case hex digits;
  ``mode_3a`` as four octal digits.

Strings are built as fixed-width Arrow buffers from digit lookups rather
than with Python string formatting, which would cost more than decoding.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pyarrow as pa

from pipeline.asterix.decode import NO_020, RawRecords
from pipeline.errors import AsterixError
from pipeline.asterix.dates import record_days

__all__ = ["OUTPUT_SCHEMA", "build_table", "site_map"]

NM_M = 1852.0  # metres per nautical mile
FT_M = 0.3048  # metres per foot
_DAY_US = 86_400_000_000

OUTPUT_SCHEMA = pa.schema(
    [
        ("radar_id", pa.string()),
        ("aircraft_id", pa.string()),
        ("time", pa.timestamp("us", tz="UTC")),
        ("range_m", pa.float64()),
        ("azimuth_deg", pa.float64()),
        ("pressure_altitude_ft", pa.float64()),
        ("mode_3a", pa.string()),
        ("track_number", pa.int32()),
        ("report_type", pa.string()),
        ("associable", pa.bool_()),
    ]
)

_TYP_TEXT = (
    "no detection",
    "psr",
    "ssr",
    "ssr+psr",
    "modes all-call",
    "modes roll-call",
    "modes all-call+psr",
    "modes roll-call+psr",
)


def _report_label(code: int) -> str:
    """Label for ``TYP | SIM << 3 | RAB << 4 | TST << 5``."""
    text = _TYP_TEXT[code & 7]
    if code & 8:
        text += " [simulated]"
    if code & 32:
        text += " [test]"
    if code & 16:
        text += " [field monitor]"
    return text


# indexed by the I048/020 code; NO_020 (64) is the last entry
_REPORT_LABELS = pa.array([_report_label(c) for c in range(NO_020)] + ["no I048/020"], pa.string())


def site_map(sites: pa.Table, path) -> dict[int, str]:
    """(SAC << 8 | SIC) -> radar_id from the sites table.

    ``sac``/``sic`` may be integers, floats or strings of them (a CSV gives
    any of these); rows without them are left out.  AsterixError (naming
    ``path``) without the columns, for values that are not integers in
    0..255, or for one SAC/SIC given to two radars.
    """
    names = set(sites.column_names)
    if not {"sac", "sic"} <= names:
        raise AsterixError(
            f"{path}: the sites table has no sac/sic columns; they are needed to map "
            "ASTERIX I048/010 data source identifiers to radar_id"
        )
    out: dict[int, str] = {}
    ids = sites.column("radar_id").to_pylist()
    for rid, sac, sic in zip(ids, sites.column("sac").to_pylist(), sites.column("sic").to_pylist()):
        try:
            if sac is None or sic is None:
                continue
            sac_i, sic_i = int(float(sac)), int(float(sic))
        except (TypeError, ValueError):
            raise AsterixError(f"sites table: radar {rid}: sac/sic {sac!r}/{sic!r} are not integers") from None
        if not (0 <= sac_i <= 255 and 0 <= sic_i <= 255):
            raise AsterixError(f"sites table: radar {rid}: sac/sic {sac_i}/{sic_i} out of range 0..255")
        key = (sac_i << 8) | sic_i
        rid = str(rid)
        if out.get(key, rid) != rid:
            raise AsterixError(f"sites table: sac/sic {sac_i}/{sic_i} given for both {out[key]} and {rid}")
        out[key] = rid
    return out


def _np(a, dtype) -> np.ndarray:
    """A zero-copy numpy view of an ``array.array`` (a fresh empty array for
    an empty one, which older numpy refuses to view)."""
    return np.frombuffer(a, dtype=dtype) if len(a) else np.zeros(0, dtype=dtype)


def _validity(valid: np.ndarray):
    """An Arrow validity bitmap for ``valid``, or None when all are valid."""
    if valid.all():
        return None
    return pa.py_buffer(np.packbits(valid, bitorder="little").tobytes())


def _fixed_width_strings(codes: np.ndarray, valid: np.ndarray) -> pa.Array:
    """A string array from an (n, w) uint8 array of characters."""
    n, w = codes.shape
    offsets = np.arange(0, (n + 1) * w, w, dtype=np.int32)
    return pa.StringArray.from_buffers(
        n,
        pa.py_buffer(offsets.tobytes()),
        pa.py_buffer(np.ascontiguousarray(codes).tobytes()),
        _validity(valid),
        null_count=int(n - valid.sum()),
    )


_HEX = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)


def _digits(values: np.ndarray, bits: int, count: int) -> np.ndarray:
    """(n, count) characters: the ``count`` lowest ``bits``-bit digits of each
    value, most significant first (4 bits: hex, 3 bits: octal)."""
    shifts = np.arange(count - 1, -1, -1, dtype=np.int64) * bits
    return _HEX[(values.astype(np.int64)[:, None] >> shifts) & ((1 << bits) - 1)]


def build_table(
    raw: RawRecords, framing: str, site_of: dict[int, str], date, skipped: Counter, stats: dict
) -> pa.Table:
    """The plot table (:data:`OUTPUT_SCHEMA`) of the decoded records.

    ``site_of`` maps SAC << 8 | SIC to radar_id (:func:`site_map`); ``date``
    is the recording's UTC start date or None.  Records whose SAC/SIC is not
    in it, or whose time of day is 24 h or more, are dropped and counted in
    ``skipped``; notes on dating go into ``stats``.
    """
    src = _np(raw.src, np.int32)
    tod = _np(raw.tod, np.int32).astype(np.int64)
    keep = np.ones(len(src), dtype=bool)

    # SAC/SIC -> radar
    uniq, inverse = np.unique(src, return_inverse=True)
    radar_names = [site_of.get(int(u)) for u in uniq]
    for u, name in zip(uniq, radar_names):
        if name is None:
            count = int(np.count_nonzero(src == u))
            skipped[f"no sac/sic in sites: {int(u) >> 8}/{int(u) & 0xFF}"] += count
            keep &= src != u
    bad_tod = tod >= 86400 * 128
    if bad_tod.any():
        skipped["time of day out of range"] += int(np.count_nonzero(bad_tod & keep))
        keep &= ~bad_tod

    sel = np.nonzero(keep)[0]
    tod = tod[sel]
    tod_s = tod / 128.0
    ref = _np(raw.ref, np.float64)[sel]
    days = record_days(tod_s, ref, framing, date, stats, raw.first_stamp)
    time_us = days * _DAY_US + (tod * 15625 + 1) // 2

    radar_idx = inverse.reshape(-1)[sel]
    radar_dict = pa.array([n if n is not None else "" for n in radar_names], pa.string())
    radar_col = radar_dict.take(pa.array(radar_idx.astype(np.int32)))

    addr = _np(raw.addr, np.int32)[sel]
    has_addr = addr >= 0
    aircraft = _fixed_width_strings(_digits(np.where(has_addr, addr, 0), 4, 6), has_addr)

    m3a = _np(raw.m3a, np.int32)[sel]
    has_m3a = m3a >= 0
    mode_3a = _fixed_width_strings(_digits(np.where(has_m3a, m3a, 0), 3, 4), has_m3a)

    fl = _np(raw.fl, np.int32)[sel]
    has_fl = fl != -32768
    pressure_ft = pa.array(fl * 25.0, pa.float64(), mask=~has_fl)

    tn = _np(raw.tn, np.int32)[sel]
    track = pa.array(tn, pa.int32(), mask=tn < 0)

    typ = _np(raw.typ, np.int8)[sel].astype(np.int32)
    report = _REPORT_LABELS.take(pa.array(typ))

    rho = _np(raw.rho, np.int32)[sel]
    theta = _np(raw.theta, np.int32)[sel]
    columns = [
        radar_col,
        aircraft,
        pa.array(time_us, pa.int64()).cast(pa.timestamp("us", tz="UTC")),
        pa.array(rho * (NM_M / 256.0), pa.float64()),
        pa.array(theta * (360.0 / 65536.0), pa.float64()),
        pressure_ft,
        mode_3a,
        track,
        report,
        pa.array(has_addr, pa.bool_()),
    ]
    return pa.Table.from_arrays(columns, schema=OUTPUT_SCHEMA)
