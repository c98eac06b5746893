"""The calendar day of each record: I048/140 carries only a time of day.

Time of day (I048/140) is in seconds of the UTC day, 0 <= t < 86400; days
are counted since 1970-01-01 (UTC).  The day comes from, in this order:

* the time stamps of the chunks the records came in (pcap/pcapng packet
  times, seconds since 1970 UTC; final record headers, a time of day): each
  record takes the day that puts it nearest its packet's time stamp
  (``date``, when given, is the UTC date of the capture's first packet).  A
  stamp more than half an hour from its record's time of day, or an hour
  from its neighbours', is not used, and the record is dated by its
  neighbours' stamps;
* else (no stamps, or most disagree with the time of day) the time of day
  unwrapped along the file, a step back of more than 12 h being the next
  day, starting on ``date`` (pcap: the first packet's date).
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

from pipeline.errors import AsterixError

__all__ = ["record_days"]


def _unwrap_days(tod_s: np.ndarray) -> np.ndarray:
    """Day offsets (0 for the first record) from unwrapping the time of day."""
    if not len(tod_s):
        return np.zeros(0, dtype=np.int64)
    unwrapped = np.unwrap(tod_s, period=86400.0)
    return np.rint((unwrapped - tod_s) / 86400.0).astype(np.int64)


def _wrapped_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` for times of day in seconds, wrapped into [-12 h, 12 h)."""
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


def record_days(
    tod_s: np.ndarray, ref: np.ndarray, framing: str, date, stats: dict, first_stamp: float = float("nan")
) -> np.ndarray:
    """Days since 1970-01-01 (UTC) of each record.

    ``tod_s`` is each record's I048/140 time of day in seconds; ``date`` a
    :class:`datetime.date` or None.  ``ref`` holds each record's packet time stamp (seconds since 1970) for
    pcap/pcapng, its final record's time of day for final, NaN otherwise;
    ``first_stamp`` is the time stamp of the capture's first packet (which
    ``date``, when given, is the UTC date of).  Notes when stamps were not
    used go into ``stats``; AsterixError if a capture has no time stamps at
    all and no ``date`` is given.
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
