"""Read ASTERIX CAT048 monoradar target reports into plot tables.

``read_asterix(path, sites, date)`` takes a recording of a radar feed (raw
data blocks, a pcap/pcapng capture of the UDP feed, a "final"-format file,
or ORADIS-wrapped blocks; the framing is detected from the content, see
:mod:`pipeline.asterix.framing`) and returns one row per CAT048 target
report in the plot-archive columns of the contract.  ``read_many`` does the
same for several files in parallel processes.

Decoding is pyasteryx's, with a lean CAT048 specification registered for
speed and for the Reserved Expansion Field; why pyasteryx and not
libasterix, and what was measured, is in :mod:`pipeline.asterix.spec`.
The work is split by layer, this module being the public entry point:

* :mod:`pipeline.asterix.framing` (with ``asterix_blocks``,
  ``asterix_records``, ``asterix_pcap``, ``asterix_udp``): where the data
  blocks are in the file;
* :mod:`pipeline.asterix.spec`: the pyasteryx specification;
* :mod:`pipeline.asterix.decode`: CAT048 records to raw item values;
* :mod:`pipeline.asterix.columns`: raw values to scaled columns, SAC/SIC to
  radar_id;
* :mod:`pipeline.asterix.dates`: the calendar day of each record.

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
  than half an hour from its record's time of day, or an hour from its
  neighbours', is not used and the record is dated by its neighbours);
  without stamps, or when most disagree with the time of day, the time of
  day is unwrapped along the file (a step back of more than 12 h is the
  next day) starting on ``date`` (pcap: the first packet's date).  See
  :mod:`pipeline.asterix.dates`.
* ``range_m``: I048/040 RHO (1/256 NM) x 1852; ``azimuth_deg``: THETA
  (360/2^16 deg).
* ``pressure_altitude_ft``: I048/090 flight level x 100 ft (standard
  atmosphere, 1013.25 hPa), NULL without I048/090; ``altitude_m`` is not
  given (CAT048 carries no geometric height): the run places the plot with
  its aircraft's ADS-B height or the height model (QNH, temperature, geoid),
  as the contract says of pressure altitudes.  The validated/garbled bits of
  I048/090 are not used to drop it.
* ``mode_3a``: I048/070 as four octal digits, NULL without it;
  ``track_number``: I048/161 (int32), NULL without it.
* ``report_type``: the I048/020 TYP meaning (``"no detection"``, ``"psr"``,
  ``"ssr"``, ``"ssr+psr"``, ``"modes all-call"``, ``"modes roll-call"``,
  ``"modes all-call+psr"``, ``"modes roll-call+psr"``), with
  ``" [simulated]"``, ``" [test]"``, ``" [field monitor]"`` appended when
  SIM, TST or RAB is set; ``"no I048/020"`` without the item.

A record without I048/010, I048/140 or I048/040 is skipped and counted, as
is one whose time of day is 24 h or more.  Damaged framing never raises (see
:mod:`pipeline.asterix.framing` for the reasons counted); a CAT048 block that
does not decode is skipped whole (``"undecodable CAT048 block"``, or
``"bad length"`` when its length did not lead to the next block).  Other
categories count as ``"unknown category N"`` (blocks).  Only a file that is
ASTERIX in no framing at all, a capture with no ASTERIX in it, a
raw/final/ORADIS file without a date, or a sites table without sac/sic
raises :class:`AsterixError` (its message names the file).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import mmap
import os
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from pipeline.asterix.columns import OUTPUT_SCHEMA, build_table, site_map
from pipeline.asterix.decode import decode_records
from pipeline.errors import AsterixError
from pipeline.asterix.framing import detect_framing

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


@dataclass
class AsterixResult:
    """What :func:`read_asterix` read from one file."""

    table: pa.Table  # one row per CAT048 target report, OUTPUT_SCHEMA
    skipped: dict[str, int]  # reason -> count of skipped blocks / records (bytes for "garbage bytes")
    framing: str  # "raw", "pcap", "pcapng", "final" (or "oradis")
    stats: dict[str, int] = field(default_factory=dict)  # blocks and records seen
    # one row per CAT021 ADS-B report, pipeline.asterix.cat021.ADSB_SCHEMA (empty without CAT021)
    adsb: pa.Table | None = None


def is_asterix_path(path) -> bool:
    """Whether ``path`` has one of the ASTERIX recording suffixes."""
    return Path(path).suffix.lower() in ASTERIX_SUFFIXES


# --------------------------------------------------------------------------
# one file


def _open(path: Path):
    """The file's bytes, memory-mapped when possible (the framing walk
    indexes into it byte by byte; a map avoids reading a large capture
    into memory).  The caller closes a returned mmap."""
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
    """``date`` as a plain :class:`datetime.date` (an aware datetime: its
    UTC date; a string: ISO ``YYYY-MM-DD``), or None."""
    if date is None or type(date) is _dt.date:
        return date
    if isinstance(date, _dt.datetime):
        return (date.astimezone(_dt.timezone.utc) if date.tzinfo else date).date()
    if isinstance(date, _dt.date):
        return _dt.date(date.year, date.month, date.day)
    return _dt.date.fromisoformat(str(date))


@contextlib.contextmanager
def _framed(path: Path, date: _dt.date | None):
    """(buffer, framing) of a recording; AsterixError naming the file when it
    cannot be read, is not ASTERIX in any framing, or needs a date it lacks."""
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
        yield buf, framing
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()


def check_asterix(path: Path, date: _dt.date | None = None) -> str:
    """The file's framing, or AsterixError for what would make it unreadable.

    Cheap (it reads only as far as the framing detection needs): lets the
    ingest refuse a bad recording before anything is written.
    """
    with _framed(Path(path), _as_date(date)) as (_, framing):
        return framing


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
    site_of = site_map(sites, path)
    with _framed(path, date) as (buf, framing):
        try:
            return _read(buf, framing, site_of, date)
        except AsterixError as exc:
            raise AsterixError(f"{path}: {exc}") from None


def _read(buf, framing: str, site_of: dict[int, str], date) -> AsterixResult:
    """Decode, then build the table, of a buffer already framed as ``framing``."""
    from pipeline.asterix import cat021

    skipped: Counter = Counter()
    raw_adsb = cat021.RawAdsb()
    raw, stats = decode_records(buf, framing, skipped, adsb=raw_adsb)
    table = build_table(raw, framing, site_of, date, skipped, stats)
    adsb = cat021.build_table(raw_adsb, framing, date, skipped, stats, raw.first_stamp)
    stats["rows"] = table.num_rows
    if adsb.num_rows:
        stats["ADS-B rows"] = adsb.num_rows
    skipped = {k: v for k, v in sorted(skipped.items()) if v}
    return AsterixResult(table=table, skipped=skipped, framing=framing, stats=stats, adsb=adsb)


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
    """``read_asterix`` in this process, the error returned if asked."""
    try:
        return read_asterix(path, sites, date)
    except AsterixError as exc:
        if not return_exceptions:
            raise
        return exc

