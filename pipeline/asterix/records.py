"""Record framings around data blocks: "final" and ORADIS.

``final``
    Each stretch of data blocks is wrapped in a record written by common
    recording tools: an 8-octet header (2-octet big-endian record length that
    counts header and trailer, board number, line number, recording day,
    3-octet big-endian time of day in 1/100 s) and a trailer of four ``0xA5``
    octets.  Board, line and day are generally 0; the time of day carries no
    calendar date.
``oradis``
    Each data block preceded by a 6-octet header (2-octet big-endian byte
    count that includes the header, 4-octet time, not used).  Also found
    inside UDP payloads (:func:`oradis_blocks`).

``kind`` is ``"final"`` or ``"oradis"`` throughout; offsets are byte offsets
into the buffer, ``n`` the end of the range looked at.  The layouts were
taken from the public descriptions of these formats; the code is ours.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

from pipeline.asterix.blocks import RESYNC_DEPTH, chain_ok, strict_end

__all__ = [
    "iter_records",
    "oradis_blocks",
    "record_chain_ok",
    "record_ok",
    "record_resync",
]

_FINAL_HEADER = 8
_FINAL_TRAILER = b"\xa5\xa5\xa5\xa5"
_FINAL_MIN = _FINAL_HEADER + len(_FINAL_TRAILER)
_ORADIS_HEADER = 6


def _final_end(p, off: int, n: int) -> int:
    """End of a well-formed final record at ``off``, or -1."""
    if off + _FINAL_MIN > n:
        return -1
    ln = (p[off] << 8) | p[off + 1]
    e = off + ln
    if ln < _FINAL_MIN or e > n or p[e - 1] != 0xA5 or bytes(p[e - 4 : e]) != _FINAL_TRAILER:
        return -1
    return e


def _oradis_end(p, off: int, n: int) -> int:
    """End of a believable ORADIS record at ``off`` (its data must start with
    a block header that ends inside it), or -1."""
    if off + _ORADIS_HEADER + 3 > n:
        return -1
    ln = (p[off] << 8) | p[off + 1]
    e = off + ln
    if ln < _ORADIS_HEADER + 3 or e > n:
        return -1
    b = strict_end(p, off + _ORADIS_HEADER, e)
    return e if b > 0 else -1


def _final_payload_ok(p, off: int, n: int) -> bool:
    """The first final record at ``off`` holds a believable block chain."""
    e = _final_end(p, off, n)
    if e < 0:
        return False
    start, end = off + _FINAL_HEADER, e - 4
    return start == end or chain_ok(p, start, end, RESYNC_DEPTH)


_REC_END = {"final": _final_end, "oradis": _oradis_end}
_REC_HEADER = {"final": _FINAL_HEADER, "oradis": _ORADIS_HEADER}
_REC_TRAILER = {"final": len(_FINAL_TRAILER), "oradis": 0}
# complete records needed before one the end of the file cuts, for a chain
_REC_TAIL = {"final": 1, "oradis": 3}


def record_chain_ok(p, off: int, n: int, depth: int, kind: str, tail_ok: int = 0, min_end: int = 1) -> bool:
    """``depth`` well-formed records in a row from ``off``, or at least
    ``min_end`` ending exactly at ``n`` (or, with ``tail_ok`` > 0, at least
    that many ending in a record the end of the buffer cuts)."""
    end_of = _REC_END[kind]
    for i in range(depth):
        e = end_of(p, off, n)
        if e < 0:
            # with tail_ok, a record the end of the file cuts closes a chain
            return 0 < tail_ok <= i and (n - off < 2 or off + ((p[off] << 8) | p[off + 1]) > n)
        if e == n:
            return i + 1 >= min_end
        off = e
    return True


def record_ok(p, x: int, n: int, kind: str) -> bool:
    """A record at ``x`` whose payload, for final, is a chain of blocks."""
    if _REC_END[kind](p, x, n) < 0:
        return False
    return kind != "final" or _final_payload_ok(p, x, n)


def record_resync(
    p,
    start: int,
    n: int,
    kind: str,
    depth: int = RESYNC_DEPTH,
    stop: int | None = None,
    tail_ok: int = 0,
    min_end: int = 1,
) -> int:
    """First offset in ``[start, stop)`` where a believable chain of
    ``depth`` records starts, else ``n``."""
    last = n if stop is None else min(stop, n)
    for x in range(start, last):
        if record_ok(p, x, n, kind) and record_chain_ok(p, x, n, depth, kind, tail_ok, min_end):
            return x
    return n


def iter_records(p, skipped: Counter, kind: str) -> Iterator[tuple[int, int, float | None]]:
    """Yield ``(payload_start, payload_end, time)`` per final/ORADIS record;
    time is the final header's time of day in seconds, None for ORADIS.

    Damage is counted in ``skipped`` as ``"bad {kind} record"`` or
    ``"truncated {kind} record"`` (the end of the file cuts it).
    """
    n = len(p)
    end_of = _REC_END[kind]
    head, tail = _REC_HEADER[kind], _REC_TRAILER[kind]
    off = 0
    while off < n:
        e = end_of(p, off, n)
        if e > 0 and kind == "final" and not _final_payload_ok(p, off, n):
            # Its length may be wrong and have swallowed whole records: does
            # a believable record chain start inside it?
            x = record_resync(p, off + 1, n, kind, tail_ok=_REC_TAIL[kind])
            if x < e:
                skipped[f"bad {kind} record"] += 1
                off = x
                continue
        if e < 0:
            x = record_resync(p, off + 1, n, kind, tail_ok=_REC_TAIL[kind])
            if n - off >= 2 and off + ((p[off] << 8) | p[off + 1]) > n and x == n:
                skipped[f"truncated {kind} record"] += 1
            else:
                skipped[f"bad {kind} record"] += 1
            off = x
            continue
        t = ((p[off + 5] << 16) | (p[off + 6] << 8) | p[off + 7]) / 100.0 if kind == "final" else None
        yield off + head, e - tail, t
        off = e


def oradis_blocks(p, n: int | None = None) -> list[tuple[int, int]] | None:
    """The data ranges of ``p`` if it is wholly a chain of ORADIS records
    (as some recorders put them in UDP datagrams), else None."""
    n = len(p) if n is None else n
    if chain_ok(p, 0, n, 2):
        return None
    out = []
    off = 0
    while off < n:
        e = _oradis_end(p, off, n)
        if e < 0:
            return None
        out.append((off + _ORADIS_HEADER, e))
        off = e
    return out or None
