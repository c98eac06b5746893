"""Read ASTERIX CAT048 monoradar target reports into plot tables.

``read_asterix(path, sites, date)`` takes a recording of a radar feed (raw
data blocks, a pcap/pcapng capture of the UDP feed, a "final"-format file,
or ORADIS-wrapped blocks; the framing is detected from the content, see
:mod:`pipeline.asterix_framing`) and returns one row per CAT048 target
report in the plot-archive columns of the contract.  ``read_many`` does the
same for several files in parallel processes.

Decoder choice.  We measured the two MIT-licensed candidates on this machine
(``benchmarks/bench_asterix.py``; 2 shared CPUs, Python 3.11, one process,
ranges over repeated runs).  On CAT048 records as a Mode S radar sends them
(the real sample's records: about 15 items, with Comm-B data, call sign,
track status, ...) libasterix 0.36.3 decodes 4,000-6,000 records/s and
pyasteryx 0.3.0 33,000-35,000; on lean simulated records (8 items)
8,000-11,000 against 46,000-78,000.  libasterix is the more complete and
mature library (generated from the specifications, every edition of every
category, encodes as well as decodes) but is five to eight times short of
the 30,000 records/s per core that ingest needs; so pyasteryx decodes, and
libasterix encodes the test fixtures and cross-checks the decoding in the
tests.  pyasteryx is young: it bundles one CAT048 edition (1.21) and no
CAT034, and its CAT048 UAP lacks the Reserved Expansion Field (FRN 28), so a
record carrying one fails.  We therefore register, through its public
specification registry, a variant of its bundled CAT048 specification: RE
added as the explicit item it is, the field definitions of the items we do
not read dropped (their lengths and structure, all the walk needs, are
kept), and the items we read left as raw integers (scaled per column with
numpy).  No item decoding is our own.  With it read_asterix runs, end to end
into an Arrow table, at 51,000-58,000 records/s on the real records (about
42,000 from the real capture, one or two records per UDP packet) and
74,000-89,000 on simulated ones; read_many over 4 files with 2 processes
reached 110,000-134,000.  The CAT048 record layout is the same in editions
1.21 to 1.32: the tests decode records carrying every item of every edition
libasterix has.  Pin pyasteryx to 0.3.x; the variant checks that the fields
it uses are still there and fails loudly if not.

Output columns (one row per CAT048 record):

* ``radar_id``: I048/010 SAC/SIC looked up in the sites table's ``sac``,
  ``sic`` columns; a record whose SAC/SIC is not there is skipped and counted
  under ``"no sac/sic in sites: SAC/SIC"``.
* ``aircraft_id``: I048/220 Mode S address, six upper-case hex digits; NULL
  without I048/220.  ``associable`` is true exactly when it is present.
* ``time``: I048/140 time of day (1/128 s) on the recording date, UTC.  The
  date is the ``date`` argument, else the UTC date of the pcap packet time
  stamps.  Raw, final and ORADIS recordings carry no calendar date (the
  final record header holds only a time of day), so they need ``date``.
  Days roll over at midnight: with packet (or final record) time stamps
  each record takes the day that puts it nearest its packet's time stamp
  (``date``, when given, is the UTC date of the first packet; a stamp more
  than half an hour from its
  record's time of day, or an hour from its neighbours', is not used and
  the record is dated by its neighbours); without stamps, or when most
  disagree with the time of day, the time of day is unwrapped along the
  file (a step back of more than 12 h is the next day) starting on ``date``
  (pcap: the first packet's date).
* ``range_m``: I048/040 RHO (1/256 NM) x 1852; ``azimuth_deg``: THETA
  (360/2^16 deg).
* ``altitude_m``: I048/090 flight level x 100 ft x 0.3048, NULL without
  I048/090.  This is *pressure altitude (standard atmosphere, 1013.25 hPa)
  taken as-is as the height of the plot*: no QNH, temperature or geoid
  correction, although the contract's altitude_m is a height above the WGS84
  ellipsoid; the difference is typically tens to a few hundred metres.  The
  validated/garbled bits of I048/090 are not used to drop it.
* ``mode_3a``: I048/070 as four octal digits, NULL without it;
  ``track_number``: I048/161 (int32), NULL without it.
* ``report_type``: the I048/020 TYP meaning (``"no detection"``, ``"psr"``,
  ``"ssr"``, ``"ssr+psr"``, ``"modes all-call"``, ``"modes roll-call"``,
  ``"modes all-call+psr"``, ``"modes roll-call+psr"``), with
  ``" [simulated]"``, ``" [test]"``, ``" [field monitor]"`` appended when
  SIM, TST or RAB is set; ``"no I048/020"`` without the item.

A record without I048/010, I048/140 or I048/040 is skipped and counted, as
is one whose time of day is 24 h or more.  Damaged framing never raises (see
:mod:`pipeline.asterix_framing` for the reasons counted); a CAT048 block that
does not decode is skipped whole (``"undecodable CAT048 block"``, or
``"bad length"`` when its length did not lead to the next block).  Other
categories count as ``"unknown category N"`` (blocks).  Only a file that is
ASTERIX in no framing at all, a capture with no ASTERIX in it, a
raw/final/ORADIS file without a date, or a sites table without sac/sic
raises :class:`AsterixError` (its message names the file).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import mmap
import os
from array import array
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.asterix_framing import AsterixError, detect_framing, iter_blocks, iter_chunks, oradis_blocks

__all__ = [
    "ASTERIX_SUFFIXES",
    "AsterixError",
    "AsterixResult",
    "OUTPUT_SCHEMA",
    "is_asterix_path",
    "read_asterix",
    "read_many",
]

ASTERIX_SUFFIXES = {".ast", ".pcap", ".pcapng", ".ff", ".raw", ".asterix"}

NM_M = 1852.0
FT_M = 0.3048
_DAY_US = 86_400_000_000

OUTPUT_SCHEMA = pa.schema(
    [
        ("radar_id", pa.string()),
        ("aircraft_id", pa.string()),
        ("time", pa.timestamp("us", tz="UTC")),
        ("range_m", pa.float64()),
        ("azimuth_deg", pa.float64()),
        ("altitude_m", pa.float64()),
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


_NO_020 = 64  # code of a record without I048/020
_REPORT_LABELS = pa.array([_report_label(c) for c in range(64)] + ["no I048/020"], pa.string())


@dataclass
class AsterixResult:
    """What :func:`read_asterix` read from one file."""

    table: pa.Table  # one row per CAT048 target report, OUTPUT_SCHEMA
    skipped: dict[str, int]  # reason -> count of skipped blocks / records (bytes for "garbage bytes")
    framing: str  # "raw", "pcap", "pcapng", "final" (or "oradis")
    stats: dict[str, int] = field(default_factory=dict)  # blocks and records seen


def is_asterix_path(path) -> bool:
    """Whether ``path`` has one of the ASTERIX recording suffixes."""
    return Path(path).suffix.lower() in ASTERIX_SUFFIXES


# --------------------------------------------------------------------------
# the CAT048 decoder (pyasteryx with a lean registered specification)

# item -> fields read, as raw integers
_USED_FIELDS = {
    "I048/010": ("SAC", "SIC"),
    "I048/140": ("ToD",),
    "I048/040": ("RHO", "THETA"),
    "I048/070": ("Mode3A",),
    "I048/090": ("FL",),
    "I048/161": ("Tn",),
    "I048/220": ("ACAddr",),
}
_LEAN_EDITION = "1.21-radalign"
_lean_spec = None


def _cat048_decoder():
    """A pyasteryx Decoder for the lean CAT048 specification."""
    from pyasteryx import Decoder, SpecRegistry

    return Decoder(registry=SpecRegistry([_cat048_spec()]), editions={48: _LEAN_EDITION}, on_error="raise")


def _cat048_spec():
    """The lean CAT048 specification, registered with pyasteryx (built once)."""
    global _lean_spec
    if _lean_spec is not None:
        return _lean_spec
    from pyasteryx import SpecRegistry
    from pyasteryx.spec import CategorySpec, ExtentSpec, ItemSpec

    base = SpecRegistry.with_bundled().get(48, "1.21")

    def bare(item):
        return dataclasses.replace(
            item,
            fields=(),
            parts=tuple(dataclasses.replace(p, fields=()) for p in item.parts),
            subfields=tuple(bare(s) for s in item.subfields),
        )

    def raw(item, names):
        by_name = {f.name: f for f in item.fields}
        missing = [n for n in names if n not in by_name]
        if missing or item.fmt != "fixed":
            raise RuntimeError(
                f"pyasteryx's CAT048 specification changed ({item.item_id} {missing}); "
                "this code was written for pyasteryx 0.3"
            )
        fields = tuple(dataclasses.replace(by_name[n], scale=None, encode=None) for n in names)
        return dataclasses.replace(item, fields=fields)

    items = {}
    for iid, item in base.items.items():
        items[iid] = raw(item, _USED_FIELDS[iid]) if iid in _USED_FIELDS else bare(item)
    # I048/020: TYP, SIM, RAB from the first extent, TST from the second, and
    # any further extent (later editions) read as nothing.
    i020 = base.items["I048/020"]
    p1, p2 = i020.parts[0], i020.parts[1]
    keep1 = tuple(dataclasses.replace(f, scale=None, encode=None) for f in p1.fields if f.name in ("TYP", "SIM", "RAB"))
    keep2 = tuple(dataclasses.replace(f, scale=None, encode=None) for f in p2.fields if f.name == "TST")
    if len(keep1) != 3 or len(keep2) != 1:
        raise RuntimeError("pyasteryx's I048/020 specification changed; written for pyasteryx 0.3")
    items["I048/020"] = dataclasses.replace(
        i020,
        parts=(
            dataclasses.replace(p1, fields=keep1),
            dataclasses.replace(p2, fields=keep2),
            ExtentSpec(length=1, fields=()),
        ),
    )
    uap = list(base.uap) + [None] * max(0, 28 - len(base.uap))
    if uap[27] is None:
        uap[27] = "I048/RE"
        items["I048/RE"] = ItemSpec(item_id="I048/RE", name="Reserved Expansion Field", fmt="explicit")
    _lean_spec = CategorySpec(category=48, name=base.name, edition=_LEAN_EDITION, uap=tuple(uap), items=items)
    return _lean_spec


# --------------------------------------------------------------------------
# sites


def _site_map(sites: pa.Table, path) -> dict[int, str]:
    """(SAC << 8 | SIC) -> radar_id from the sites table."""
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


# --------------------------------------------------------------------------
# reading


def _open(path: Path):
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            return b""
        try:
            return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError):
            fh.seek(0)
            return fh.read()


def _as_date(date) -> _dt.date | None:
    if date is None or type(date) is _dt.date:
        return date
    if isinstance(date, _dt.datetime):
        return (date.astimezone(_dt.timezone.utc) if date.tzinfo else date).date()
    if isinstance(date, _dt.date):
        return _dt.date(date.year, date.month, date.day)
    return _dt.date.fromisoformat(str(date))


def read_asterix(path: Path, sites: pa.Table, date: _dt.date | None = None) -> AsterixResult:
    """Decode the CAT048 target reports of one ASTERIX recording.

    ``date`` is the UTC date the recording starts on (required for raw,
    final and ORADIS files; for captures it overrides the packet dates).
    Raises AsterixError (message names the file) when the file cannot be
    read, is not ASTERIX in any framing, is raw/final/ORADIS without
    ``date``, or the sites table has no sac/sic columns.
    """
    path = Path(path)
    date = _as_date(date)
    site_of = _site_map(sites, path)
    try:
        buf = _open(path)
    except OSError as exc:
        raise AsterixError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        try:
            framing = detect_framing(buf)
        except AsterixError as exc:
            raise AsterixError(f"{path}: {exc}") from None
        if framing in ("raw", "final", "oradis") and date is None:
            raise AsterixError(
                f"{path}: {framing}-format ASTERIX carries no calendar date; "
                "give the recording date (UTC) with --date YYYY-MM-DD"
            )
        try:
            return _read(buf, framing, site_of, date, path)
        except AsterixError as exc:
            raise AsterixError(f"{path}: {exc}") from None
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()


def _read(buf, framing: str, site_of: dict[int, str], date, path) -> AsterixResult:
    from pyasteryx import DecodeError
    from pyasteryx.parser import parse_record

    spec = _cat048_spec()
    skipped: Counter = Counter()
    src_a, tod_a, rho_a, theta_a = array("i"), array("i"), array("i"), array("i")
    fl_a, m3a_a, tn_a, addr_a, typ_a = array("i"), array("i"), array("i"), array("i"), array("b")
    ref_a = array("d")
    n_blocks = n_cat048_blocks = n_records = 0
    n_chunks = n_asterix_chunks = 0
    nan = float("nan")
    k010, k140, k020, k040, k070, k090, k161, k220 = (
        "I048/010", "I048/140", "I048/020", "I048/040", "I048/070", "I048/090", "I048/161", "I048/220",
    )  # fmt: skip

    packets = framing in ("pcap", "pcapng")
    n_oradis = 0
    first_stamp = nan
    for payload, ref in iter_chunks(buf, framing, skipped):
        n_chunks += 1
        ref = nan if ref is None else ref
        if first_stamp != first_stamp and packets:  # the file's first packet time
            first_stamp = ref
        local = Counter() if packets else skipped
        any_block = False
        ranges = oradis_blocks(payload) if packets else None
        if ranges:
            n_oradis += 1
            walk = (b for s0, e0 in ranges for b in iter_blocks(payload, local, s0, e0))
        else:
            walk = iter_blocks(payload, local)
        for cat, s, e, suspect in walk:
            any_block = True
            n_blocks += 1
            if cat != 48:
                skipped[f"unknown category {cat}"] += 1
                continue
            n_cat048_blocks += 1
            messages = []
            pos = s + 3
            try:
                while pos < e:
                    m, pos = parse_record(spec, payload, pos, e)
                    messages.append(m.items)
            except DecodeError:
                skipped["bad length" if suspect else "undecodable CAT048 block"] += 1
                continue
            for it in messages:
                n_records += 1
                d010 = it.get(k010)
                d140 = it.get(k140)
                d040 = it.get(k040)
                if d010 is None or d140 is None or d040 is None:
                    skipped[
                        "record without I048/010" if d010 is None
                        else "record without I048/140" if d140 is None
                        else "record without I048/040"
                    ] += 1  # fmt: skip
                    continue
                src_a.append((d010["SAC"] << 8) | d010["SIC"])
                tod_a.append(d140["ToD"])
                rho_a.append(d040["RHO"])
                theta_a.append(d040["THETA"])
                d = it.get(k090)
                fl_a.append(-32768 if d is None else d["FL"])
                d = it.get(k070)
                m3a_a.append(-1 if d is None else d["Mode3A"])
                d = it.get(k161)
                tn_a.append(-1 if d is None else d["Tn"])
                d = it.get(k220)
                addr_a.append(-1 if d is None else d["ACAddr"])
                d = it.get(k020)
                typ_a.append(
                    _NO_020 if d is None
                    else d["TYP"] | (d["SIM"] << 3) | (d["RAB"] << 4) | (d.get("TST", 0) << 5)
                )  # fmt: skip
                ref_a.append(ref)
        if packets:
            if any_block or any(k != "garbage bytes" for k in local):
                n_asterix_chunks += 1  # ASTERIX, if perhaps damaged
                skipped.update(local)
            else:
                skipped["non-ASTERIX UDP payload"] += 1
        elif any_block:
            n_asterix_chunks += 1

    if packets and n_chunks and not n_asterix_chunks:
        raise AsterixError(f"{framing} capture holds no ASTERIX data ({n_chunks} UDP payloads, none ASTERIX)")
    if not packets and not n_blocks:
        raise AsterixError(f"not an ASTERIX recording (no data block found in {framing} framing)")

    stats = {
        "data blocks": n_blocks,
        "CAT048 blocks": n_cat048_blocks,
        "CAT048 records": n_records,
    }
    if packets:
        stats["UDP payloads"] = n_chunks
        if n_oradis:
            stats["ORADIS-wrapped UDP payloads"] = n_oradis
    elif framing in ("final", "oradis"):
        stats[f"{framing} records"] = n_chunks
    table = _build_table(
        src_a, tod_a, rho_a, theta_a, fl_a, m3a_a, tn_a, addr_a, typ_a, ref_a,
        framing, site_of, date, skipped, stats, first_stamp,
    )  # fmt: skip
    stats["rows"] = table.num_rows
    skipped = {k: v for k, v in sorted(skipped.items()) if v}
    return AsterixResult(table=table, skipped=skipped, framing=framing, stats=stats)


# --------------------------------------------------------------------------
# columns


def _np(a: array, dtype) -> np.ndarray:
    return np.frombuffer(a, dtype=dtype) if len(a) else np.zeros(0, dtype=dtype)


def _validity(valid: np.ndarray):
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
    shifts = np.arange(count - 1, -1, -1, dtype=np.int64) * bits
    return _HEX[(values.astype(np.int64)[:, None] >> shifts) & ((1 << bits) - 1)]


def _unwrap_days(tod_s: np.ndarray) -> np.ndarray:
    """Day offsets (0 for the first record) from unwrapping the time of day."""
    if not len(tod_s):
        return np.zeros(0, dtype=np.int64)
    unwrapped = np.unwrap(tod_s, period=86400.0)
    return np.rint((unwrapped - tod_s) / 86400.0).astype(np.int64)


def _wrapped_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a - b + 43200.0) % 86400.0 - 43200.0


def _fill_nan(a: np.ndarray) -> np.ndarray:
    """Forward- then back-fill NaN (stamps not used, or missing: pcapng
    simple packets have none)."""
    bad = ~np.isfinite(a)
    if not bad.any() or bad.all():
        return a
    idx = np.where(~bad, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    first = np.argmax(~bad)
    out[: first] = a[first]
    return out


def _like_neighbours(ref: np.ndarray, window: int = 5, tolerance_s: float = 3600.0) -> np.ndarray:
    """Which packet stamps lie within ``tolerance_s`` of the median of the
    ``window`` packets around them (a corrupted stamp sticks out)."""
    if len(ref) < 3:
        return np.ones(len(ref), dtype=bool)
    change = np.empty(len(ref), dtype=bool)
    change[0] = True
    change[1:] = ref[1:] != ref[:-1]
    starts = np.flatnonzero(change)
    stamps = ref[starts]  # one per packet
    half = window // 2
    padded = np.concatenate([np.full(half, stamps[0]), stamps, np.full(half, stamps[-1])])
    med = np.median(np.lib.stride_tricks.sliding_window_view(padded, window), axis=1)
    with np.errstate(invalid="ignore"):
        ok = np.abs(stamps - med) < tolerance_s
    return np.repeat(ok, np.diff(np.append(starts, len(ref))))


# a packet (or final record) time stamp is used to pick a record's day only
# if it is within this of the record's own time of day
_AGREE_S = 1800.0


def _days(
    tod_s: np.ndarray, ref: np.ndarray, framing: str, date, stats: dict, first_stamp: float = float("nan")
) -> np.ndarray:
    """Days since 1970-01-01 (UTC) of each record.

    ``ref`` holds each record's packet time stamp (seconds since 1970) for
    pcap/pcapng, its final record's time of day for final, NaN otherwise;
    ``first_stamp`` is the time stamp of the capture's first packet (which
    ``date``, when given, is the UTC date of).
    """
    n = len(tod_s)
    date_days = None if date is None else (date - _dt.date(1970, 1, 1)).days
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    packets = framing in ("pcap", "pcapng")
    if packets or framing == "final":
        with np.errstate(invalid="ignore"):
            ref_tod = ref % 86400.0 if packets else ref
            agree = np.isfinite(ref) & (np.abs(_wrapped_gap(ref_tod, tod_s)) < _AGREE_S)
            if packets:
                agree &= _like_neighbours(ref)
        if packets and not agree.any() and not np.isfinite(ref).any():
            if date_days is None:
                raise AsterixError("the capture has no packet time stamps; give the recording date with --date")
            return date_days + _unwrap_days(tod_s)
        if agree.mean() >= 0.5:
            if not agree.all():
                stats["records dated by neighbouring time stamps"] = int(n - agree.sum())
            ref = _fill_nan(np.where(agree, ref, np.nan))
            if packets:
                if date_days is not None:  # the date of the first packet
                    anchor = first_stamp if abs(first_stamp - ref[0]) < 86400.0 else ref[0]
                    ref = ref + (date_days - np.floor(anchor / 86400.0)) * 86400.0
                return np.rint((ref - tod_s) / 86400.0).astype(np.int64)
            rel = np.unwrap(ref, period=86400.0)  # the first record's stamp is on `date`
            return date_days + np.rint((rel - tod_s) / 86400.0).astype(np.int64)
        stats[f"{'packet' if packets else 'final'} time stamps ignored (disagree with I048/140)"] = 1
        if packets and date_days is None:
            finite = ref[np.isfinite(ref)]
            date_days = int(np.floor(finite[0] / 86400.0))
    return date_days + _unwrap_days(tod_s)


def _build_table(
    src_a, tod_a, rho_a, theta_a, fl_a, m3a_a, tn_a, addr_a, typ_a, ref_a,
    framing, site_of, date, skipped, stats, first_stamp,
) -> pa.Table:  # fmt: skip
    src = _np(src_a, np.int32)
    tod = _np(tod_a, np.int32).astype(np.int64)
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
    ref = _np(ref_a, np.float64)[sel]
    days = _days(tod_s, ref, framing, date, stats, first_stamp)
    time_us = days * _DAY_US + (tod * 15625 + 1) // 2

    radar_idx = inverse.reshape(-1)[sel]
    radar_dict = pa.array([n if n is not None else "" for n in radar_names], pa.string())
    radar_col = radar_dict.take(pa.array(radar_idx.astype(np.int32)))

    addr = _np(addr_a, np.int32)[sel]
    has_addr = addr >= 0
    aircraft = _fixed_width_strings(_digits(np.where(has_addr, addr, 0), 4, 6), has_addr)

    m3a = _np(m3a_a, np.int32)[sel]
    has_m3a = m3a >= 0
    mode_3a = _fixed_width_strings(_digits(np.where(has_m3a, m3a, 0), 3, 4), has_m3a)

    fl = _np(fl_a, np.int32)[sel]
    has_fl = fl != -32768
    altitude = pa.array(fl * (25.0 * FT_M), pa.float64(), mask=~has_fl)

    tn = _np(tn_a, np.int32)[sel]
    track = pa.array(tn, pa.int32(), mask=tn < 0)

    typ = _np(typ_a, np.int8)[sel].astype(np.int32)
    report = _REPORT_LABELS.take(pa.array(typ))

    rho = _np(rho_a, np.int32)[sel]
    theta = _np(theta_a, np.int32)[sel]
    columns = [
        radar_col,
        aircraft,
        pa.array(time_us, pa.int64()).cast(pa.timestamp("us", tz="UTC")),
        pa.array(rho * (NM_M / 256.0), pa.float64()),
        pa.array(theta * (360.0 / 65536.0), pa.float64()),
        altitude,
        mode_3a,
        track,
        report,
        pa.array(has_addr, pa.bool_()),
    ]
    return pa.Table.from_arrays(columns, schema=OUTPUT_SCHEMA)


# --------------------------------------------------------------------------
# several files


def read_many(
    paths: Iterable[Path],
    sites: pa.Table,
    date: _dt.date | None = None,
    *,
    max_workers: int | None = None,
    return_exceptions: bool = False,
) -> list[AsterixResult | AsterixError]:
    """``read_asterix`` for each path, in parallel processes; results in order.

    ``max_workers`` defaults to one process per file up to the number of
    CPUs; 1 (or a single file) reads in this process.  With
    ``return_exceptions`` an unreadable file's AsterixError takes its place in
    the list; otherwise the first one (in path order) is raised.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        return []
    workers = max_workers if max_workers is not None else min(len(paths), os.cpu_count() or 1)
    if workers <= 1 or len(paths) == 1:
        return [_one(p, sites, date, return_exceptions) for p in paths]
    import multiprocessing

    # spawn: never fork a parent that may hold database or thread-pool state
    ctx = multiprocessing.get_context("spawn")
    results: list = []
    with ProcessPoolExecutor(max_workers=min(workers, len(paths)), mp_context=ctx) as pool:
        futures = [pool.submit(read_asterix, p, sites, date) for p in paths]
        try:
            for fut in futures:
                try:
                    results.append(fut.result())
                except AsterixError as exc:
                    if not return_exceptions:
                        raise
                    results.append(exc)
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return results


def _one(path: Path, sites: pa.Table, date, return_exceptions: bool):
    try:
        return read_asterix(path, sites, date)
    except AsterixError as exc:
        if not return_exceptions:
            raise
        return exc

