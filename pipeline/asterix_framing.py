"""Framing of ASTERIX recordings: find the data blocks inside a file.

This module knows nothing about what is inside a data block; it only finds
them.  These framings are recognised from the content (never from the file
name):

``raw``
    Data blocks back to back (``CAT`` octet, 2-octet big-endian ``LEN`` that
    counts the 3 header octets, records).  No time stamps.
``final``
    Each stretch of data blocks is wrapped in a record written by common
    recording tools: an 8-octet header (2-octet big-endian record length that
    counts header and trailer, board number, line number, recording day,
    3-octet big-endian time of day in 1/100 s) and a trailer of four ``0xA5``
    octets.  Board, line and day are generally 0; the time of day carries no
    calendar date.
``oradis``
    Each data block preceded by a 6-octet header (2-octet byte count that
    includes the header, 4-octet time).  Also recognised inside UDP payloads.
``pcap`` / ``pcapng``
    Packet captures of the UDP feed (classic libpcap with micro- or
    nanosecond time stamps in either byte order; pcapng with its per-interface
    time resolution and offset).  Link layers: Ethernet (with 802.1Q/802.1ad
    tags), Linux cooked capture v1/v2, BSD loopback, raw IPv4/IPv6.  IPv4
    fragments are reassembled; the UDP payload is taken as one datagram of
    data blocks.

Damage never raises: whatever cannot be framed is counted in a
``skipped`` dictionary (reason -> count) and walking resumes at the next
offset where a believable chain starts (of data blocks, final or ORADIS
records, pcap records, pcapng blocks).  Only a file that frames as ASTERIX
nowhere raises :class:`AsterixError`.

A data block is *believable* when its category is a known one, its length
fits, and its first record's FSPEC announces FRN 1 (the data source
identifier, first in nearly every UAP); a chain is several such blocks in a
row.  Detection asks for more blocks in a row the bigger the file (random
bytes pass the single-block test with probability ~0.06), so random data of
any size is refused, while a single-block file is still read.

The layouts were taken from the public descriptions of these formats (the
final format: an 8-octet header and a 0xA5A5A5A5 trailer; ORADIS: a 6-octet
header; libpcap and pcapng per their specifications); the code is ours.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterator

__all__ = [
    "AsterixError",
    "KNOWN_CATEGORIES",
    "detect_framing",
    "iter_blocks",
    "iter_chunks",
    "oradis_blocks",
]


class AsterixError(Exception):
    """An ASTERIX file cannot be read at all (message names the file)."""


# Categories with a published specification (EUROCONTROL and the commonly
# seen non-standard ones).  Used only to judge whether bytes *look like* the
# start of a data block when re-synchronising after damage or detecting the
# framing; a well-chained block of any other category is still walked over.
KNOWN_CATEGORIES = frozenset(
    {
        1, 2, 3, 4, 7, 8, 9, 10, 11, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24,
        25, 30, 31, 32, 33, 34, 35, 36, 39, 48, 61, 62, 63, 65, 150, 205,
        240, 247, 252, 253,
    }
)  # fmt: skip

# How many well-formed blocks in a row (or a run ending exactly at the end of
# the buffer) make an offset believable: during a walk, and when detecting.
_RESYNC_DEPTH = 4
_DETECT_DEPTH = 8
# Garbage allowed before the first believable block when detecting.
_DETECT_WINDOW = 64 * 1024

_FINAL_HEADER = 8
_FINAL_TRAILER = b"\xa5\xa5\xa5\xa5"
_FINAL_MIN = _FINAL_HEADER + len(_FINAL_TRAILER)
_ORADIS_HEADER = 6


# --------------------------------------------------------------------------
# data blocks


def _block_end(p, off: int, n: int) -> int:
    """End of a plausible block header at ``off`` (lenient), or -1."""
    if off + 3 > n:
        return -1
    ln = (p[off + 1] << 8) | p[off + 2]
    if p[off] == 0 or ln < 3 or off + ln > n:
        return -1
    return off + ln


def _strict_end(p, off: int, n: int) -> int:
    """Like :func:`_block_end`, but the category must be known and the first
    record's FSPEC must announce FRN 1 (the data source identifier, first in
    nearly every UAP)."""
    end = _block_end(p, off, n)
    if end < 0 or p[off] not in KNOWN_CATEGORIES:
        return -1
    if end > off + 3 and not p[off + 3] & 0x80:
        return -1
    return end


def _chain_ok(p, off: int, n: int, depth: int, tail_ok: int = 0, min_end: int = 1) -> bool:
    """``depth`` strict blocks in a row from ``off``, or at least ``min_end``
    ending exactly at ``n`` (or, with ``tail_ok`` > 0, at least that many
    ending in a block that the end of the buffer cuts)."""
    for i in range(depth):
        end = _strict_end(p, off, n)
        if end < 0:
            return 0 < tail_ok <= i and _cut_block(p, off, n)
        if end == n:
            return i + 1 >= min_end
        off = end
    return True


def _cut_block(p, off: int, n: int) -> bool:
    """A known-category block header at ``off`` whose block the end cuts."""
    if p[off] not in KNOWN_CATEGORIES:
        return False
    if off + 4 > n:
        return True
    return bool(p[off + 3] & 0x80) and off + ((p[off + 1] << 8) | p[off + 2]) > n


def _next_ok(p, off: int, n: int) -> bool:
    """Does a block follow at ``off``?  A known-category block, or a block of
    any other category that is itself followed by a known one (or the end)."""
    if _strict_end(p, off, n) > 0:
        return True
    e = _block_end(p, off, n)
    return e > 0 and (e == n or _strict_end(p, e, n) > 0)


def _resync(p, start: int, n: int, depth: int = _RESYNC_DEPTH) -> int:
    """First offset >= ``start`` where a believable chain starts, else ``n``."""
    cats = KNOWN_CATEGORIES
    for x in range(start, n - 2):
        if p[x] in cats and _chain_ok(p, x, n, depth, tail_ok=2):
            return x
    return n


def _gap_reason(p, off: int, x: int, n: int) -> str:
    """Why ``p[off:x]`` (no block starts there; ``x`` is where the walk
    resumes) is skipped."""
    if p[off] in KNOWN_CATEGORIES and (off + 3 >= n or p[off + 3] & 0x80):
        # looks like a block header whose length is impossible or too long
        ln = (p[off + 1] << 8) | p[off + 2] if off + 3 <= n else n
        if off + ln > n and x == n:
            return "truncated block"
        if ln < 3 or off + ln > x:
            return "bad length"
    return "garbage bytes"


def iter_blocks(
    p, skipped: Counter, start: int = 0, end: int | None = None
) -> Iterator[tuple[int, int, int, bool]]:
    """Walk the data blocks in ``p[start:end]``.

    Yields ``(category, block_start, block_end, suspect)``; ``suspect`` is set
    for a block that is not followed by another block header (its length may
    be wrong: if its records do not decode, the caller should call it
    "bad length").  Damage is counted in ``skipped``:

    * ``"truncated block"``: a block runs past the end of the file, packet or
      final record;
    * ``"bad length"``: a block's length does not lead to the next block
      (another block starts inside it), or is impossible (< 3);
    * ``"garbage bytes"``: bytes between blocks that frame as nothing
      (the count is in bytes).
    """
    n = len(p) if end is None else end
    off = start
    while off < n:
        e = _block_end(p, off, n)
        if e > 0:
            if e == n:
                yield p[off], off, e, False
                return
            if _next_ok(p, e, n):
                yield p[off], off, e, False
                off = e
                continue
            # The block fits, but what follows is no block: either this
            # block's length is wrong, or garbage follows it.
            x = _resync(p, off + 1, n)
            if x < e:
                # another believable chain starts inside this "block"
                skipped["bad length"] += 1
                off = x
                continue
            # garbage (or a cut block) follows a block that looks whole
            reason = _gap_reason(p, e, x, n)
            yield p[off], off, e, reason != "truncated block"
            if x > e:
                skipped[reason] += x - e if reason == "garbage bytes" else 1
            off = x
            continue
        # No block header here at all.
        x = _resync(p, off + 1, n)
        reason = _gap_reason(p, off, x, n)
        skipped[reason] += x - off if reason == "garbage bytes" else 1
        off = x


# --------------------------------------------------------------------------
# record framings: final (8-octet header, A5A5A5A5 trailer) and ORADIS
# (6-octet header: 2-octet byte count including the header, 4-octet time)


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
    b = _strict_end(p, off + _ORADIS_HEADER, e)
    return e if b > 0 else -1


_REC_END = {"final": _final_end, "oradis": _oradis_end}
_REC_HEADER = {"final": _FINAL_HEADER, "oradis": _ORADIS_HEADER}
_REC_TRAILER = {"final": len(_FINAL_TRAILER), "oradis": 0}
# complete records needed before one the end of the file cuts, for a chain
_REC_TAIL = {"final": 1, "oradis": 3}


def _rec_chain_ok(p, off: int, n: int, depth: int, kind: str, tail_ok: int = 0, min_end: int = 1) -> bool:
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


def _rec_ok(p, x: int, n: int, kind: str) -> bool:
    """A record at ``x`` whose payload, for final, is a chain of blocks."""
    if _REC_END[kind](p, x, n) < 0:
        return False
    return kind != "final" or _final_payload_ok(p, x, n)


def _rec_resync(
    p,
    start: int,
    n: int,
    kind: str,
    depth: int = _RESYNC_DEPTH,
    stop: int | None = None,
    tail_ok: int = 0,
    min_end: int = 1,
) -> int:
    last = n if stop is None else min(stop, n)
    for x in range(start, last):
        if _rec_ok(p, x, n, kind) and _rec_chain_ok(p, x, n, depth, kind, tail_ok, min_end):
            return x
    return n


def _iter_records(p, skipped: Counter, kind: str) -> Iterator[tuple[int, int, float | None]]:
    """Yield ``(payload_start, payload_end, time)`` per final/ORADIS record;
    time is the final header's time of day in seconds, None for ORADIS."""
    n = len(p)
    end_of = _REC_END[kind]
    head, tail = _REC_HEADER[kind], _REC_TRAILER[kind]
    off = 0
    while off < n:
        e = end_of(p, off, n)
        if e > 0 and kind == "final" and not _final_payload_ok(p, off, n):
            # Its length may be wrong and have swallowed whole records: does
            # a believable record chain start inside it?
            x = _rec_resync(p, off + 1, n, kind, tail_ok=_REC_TAIL[kind])
            if x < e:
                skipped[f"bad {kind} record"] += 1
                off = x
                continue
        if e < 0:
            x = _rec_resync(p, off + 1, n, kind, tail_ok=_REC_TAIL[kind])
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
    if _chain_ok(p, 0, n, 2):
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


# --------------------------------------------------------------------------
# pcap / pcapng

_PCAP_MAGICS = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6),
    b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9),
    b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
_PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"

_LINK_NULL = 0
_LINK_ETHERNET = 1
_LINK_RAW = (101, 12, 14)
_LINK_IPV4 = 228
_LINK_IPV6 = 229
_LINK_SLL = 113
_LINK_SLL2 = 276
_LINK_LOOP = 108
_SUPPORTED_LINKS = {_LINK_NULL, _LINK_ETHERNET, _LINK_IPV4, _LINK_IPV6, _LINK_SLL, _LINK_SLL2, _LINK_LOOP, *_LINK_RAW}


class _Packets:
    """Turns link-layer frames into UDP payloads (with IPv4 reassembly)."""

    def __init__(self, skipped: Counter) -> None:
        self.skipped = skipped
        self.fragments: dict[tuple, dict] = {}
        self.udp_payloads = 0

    def frame(self, data, link: int) -> bytes | None:
        """The UDP payload of one captured frame, or None (counted)."""
        ip = self._ip_of(data, link)
        if ip is None:
            return None
        return self._udp_of(ip)

    def _ip_of(self, d, link: int):
        n = len(d)
        if link == _LINK_ETHERNET:
            if n < 14:
                self.skipped["truncated packet"] += 1
                return None
            et = (d[12] << 8) | d[13]
            off = 14
            while et in (0x8100, 0x88A8, 0x9100) and off + 4 <= n:
                et = (d[off + 2] << 8) | d[off + 3]
                off += 4
            if et not in (0x0800, 0x86DD):
                self.skipped["non-IP packet"] += 1
                return None
            return d[off:]
        if link in _LINK_RAW or link in (_LINK_IPV4, _LINK_IPV6):
            return d
        if link in (_LINK_NULL, _LINK_LOOP):
            return d[4:]
        if link == _LINK_SLL:
            if n < 16:
                self.skipped["truncated packet"] += 1
                return None
            et = (d[14] << 8) | d[15]
            if et not in (0x0800, 0x86DD):
                self.skipped["non-IP packet"] += 1
                return None
            return d[16:]
        if link == _LINK_SLL2:
            if n < 20:
                self.skipped["truncated packet"] += 1
                return None
            et = (d[0] << 8) | d[1]
            if et not in (0x0800, 0x86DD):
                self.skipped["non-IP packet"] += 1
                return None
            return d[20:]
        self.skipped["unsupported link type"] += 1
        return None

    def _udp_of(self, ip):
        n = len(ip)
        if n < 1:
            self.skipped["truncated packet"] += 1
            return None
        version = ip[0] >> 4
        if version == 4:
            ihl = (ip[0] & 0x0F) * 4
            if n < 20 or ihl < 20 or n < ihl:
                self.skipped["truncated packet"] += 1
                return None
            total = (ip[2] << 8) | ip[3]
            if total < ihl:
                self.skipped["truncated packet"] += 1
                return None
            if total > n:
                # snap length cut the packet: keep what there is
                self.skipped["truncated packet"] += 1
                total = n
            proto = ip[9]
            flags_frag = (ip[6] << 8) | ip[7]
            more = bool(flags_frag & 0x2000)
            frag_off = (flags_frag & 0x1FFF) * 8
            body = ip[ihl:total]
            if proto != 17:
                if frag_off == 0:
                    self.skipped["non-UDP packet"] += 1
                return None
            if more or frag_off:
                body = self._reassemble(ip, frag_off, more, bytes(body))
                if body is None:
                    return None
        elif version == 6:
            if n < 40:
                self.skipped["truncated packet"] += 1
                return None
            nxt = ip[6]
            off = 40
            plen = (ip[4] << 8) | ip[5]
            end = min(n, 40 + plen) if plen else n
            # walk the common extension headers
            while nxt in (0, 43, 60) and off + 8 <= end:
                nxt, off = ip[off], off + 8 + ip[off + 1] * 8
            if nxt == 44:
                self.skipped["IPv6 fragment"] += 1
                return None
            if nxt != 17:
                self.skipped["non-UDP packet"] += 1
                return None
            body = ip[off:end]
        else:
            self.skipped["non-IP packet"] += 1
            return None
        if len(body) < 8:
            self.skipped["truncated packet"] += 1
            return None
        ulen = (body[4] << 8) | body[5]
        payload = body[8:ulen] if 8 <= ulen <= len(body) else body[8:]
        self.udp_payloads += 1
        return payload

    def _reassemble(self, ip, frag_off: int, more: bool, body: bytes):
        key = (bytes(ip[12:20]), ip[4], ip[5])
        entry = self.fragments.setdefault(key, {"parts": {}, "total": None})
        entry["parts"][frag_off] = body
        if not more:
            entry["total"] = frag_off + len(body)
        total = entry["total"]
        if total is None:
            return None
        have = 0
        pieces = []
        for o in sorted(entry["parts"]):
            if o > have:
                return None  # still a hole
            piece = entry["parts"][o]
            if o + len(piece) > have:
                pieces.append(piece[have - o :])
                have = o + len(piece)
        if have < total:
            return None
        del self.fragments[key]
        return b"".join(pieces)[:total]

    def finish(self) -> None:
        if self.fragments:
            self.skipped["incomplete IP fragments"] += len(self.fragments)
            self.fragments.clear()


_PCAP_MAX = 0x40000  # 256 KiB: more than any real snap length


class _PcapRecords:
    """Plausibility of classic pcap record headers (for walking and resync)."""

    def __init__(self, p, n: int, endian: str, frac_max: int) -> None:
        self.p, self.n = p, n
        self.rec = struct.Struct(endian + "IIII")
        self.frac_max = frac_max

    def end(self, off: int) -> int:
        """End of a plausible record at ``off``; -1 implausible; -2 plausible
        header whose data the end of the file cuts."""
        if off + 16 > self.n:
            return -2 if off < self.n else -1
        _sec, frac, incl, orig = self.rec.unpack_from(self.p, off)
        if frac >= self.frac_max or incl > _PCAP_MAX or orig < incl or orig > _PCAP_MAX:
            return -1
        e = off + 16 + incl
        return e if e <= self.n else -2

    def chain_ok(self, off: int, depth: int = _RESYNC_DEPTH) -> bool:
        for i in range(depth):
            e = self.end(off)
            if e == -1:
                return False
            if e == -2:
                return i > 0
            if e == self.n:
                return True
            off = e
        return True

    def resync(self, start: int) -> int:
        for x in range(start, self.n - 15):
            if self.end(x) > 0 and self.chain_ok(x):
                return x
        return self.n


def _iter_pcap(p, skipped: Counter) -> Iterator[tuple[bytes, float]]:
    n = len(p)
    if n < 24:
        raise AsterixError("truncated pcap header")
    endian, unit = _PCAP_MAGICS[bytes(p[:4])]
    link = struct.unpack_from(endian + "I", p, 20)[0] & 0xFFFF
    if link not in _SUPPORTED_LINKS:
        raise AsterixError(f"pcap link type {link} is not supported")
    recs = _PcapRecords(p, n, endian, 1_000_000 if unit == 1e-6 else 1_000_000_000)
    header = recs.rec
    packets = _Packets(skipped)
    off = 24
    while off < n:
        if off + 16 > n:
            skipped["truncated pcap record"] += 1
            break
        e = recs.end(off)
        if e == -1:
            skipped["bad pcap record"] += 1
            off = recs.resync(off + 1)
            continue
        nxt = e
        if e == -2:  # plausible header whose packet the end of the file cuts
            x = recs.resync(off + 1)
            if x < n:
                skipped["bad pcap record"] += 1
                off = x
                continue
            skipped["truncated pcap record"] += 1
            e = nxt = n
        elif e < n and recs.end(e) == -1:
            # no record header follows: a wrong length, or garbage after it
            x = recs.resync(off + 1)
            skipped["bad pcap record"] += 1
            if x < e:
                off = x
                continue
            nxt = x
        sec, frac, _incl, _orig = header.unpack_from(p, off)
        payload = packets.frame(p[off + 16 : e], link)
        if payload is not None:
            yield payload, sec + frac * unit
        off = nxt
    packets.finish()


def _tsresol(opts, endian: str) -> tuple[float, float]:
    """(seconds per tick, offset seconds) from IDB options."""
    resol, tsoff = 1e-6, 0.0
    i = 0
    while i + 4 <= len(opts):
        code, ln = struct.unpack_from(endian + "HH", opts, i)
        val = opts[i + 4 : i + 4 + ln]
        if code == 0:
            break
        if code == 9 and ln >= 1:
            v = val[0]
            resol = 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
        elif code == 14 and ln >= 8:
            tsoff = float(struct.unpack_from(endian + "q", val, 0)[0])
        i += 4 + ((ln + 3) & ~3)
    return resol, tsoff


def _ng_end(p, off: int, n: int, endian: str) -> int:
    """End of a well-formed pcapng block at ``off`` (its total length is
    repeated at its end); -1 if none; -2 if the end of the file cuts it."""
    if off + 12 > n:
        return -2 if off < n else -1
    _btype, blen = struct.unpack_from(endian + "II", p, off)
    if blen < 12 or blen % 4 or blen > _PCAP_MAX * 256:
        return -1
    if off + blen > n:
        return -2
    if struct.unpack_from(endian + "I", p, off + blen - 4)[0] != blen:
        return -1
    return off + blen


def _ng_resync(p, start: int, n: int, endian: str) -> int:
    for x in range(start, n - 11):
        e = _ng_end(p, x, n, endian)
        if e > 0 and (e == n or _ng_end(p, e, n, endian) != -1):
            return x
    return n


def _iter_pcapng(p, skipped: Counter) -> Iterator[tuple[bytes, float]]:
    n = len(p)
    packets = _Packets(skipped)
    endian = "<"
    interfaces: list[tuple[int, float, float, int]] = []  # link, resol, offset, snaplen
    last_ts = float("nan")
    off = 0
    while off < n:
        if bytes(p[off : off + 4]) == _PCAPNG_SHB:
            bom = bytes(p[off + 8 : off + 12])
            if bom in (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"):
                endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">"
                interfaces = []
        e = _ng_end(p, off, n, endian)
        nxt = e
        if e == -1:
            skipped["bad pcapng block"] += 1
            off = _ng_resync(p, off + 1, n, endian)
            continue
        if e == -2:
            x = _ng_resync(p, off + 1, n, endian)
            if x == n:
                skipped["truncated pcapng block"] += 1
                break
            skipped["bad pcapng block"] += 1
            off = x
            continue
        if e < n and _ng_end(p, e, n, endian) == -1:
            # no block follows: a wrong length, or garbage after this block
            x = _ng_resync(p, off + 1, n, endian)
            skipped["bad pcapng block"] += 1
            if x < e:
                off = x
                continue
            nxt = x
        btype, blen = struct.unpack_from(endian + "II", p, off)
        body = p[off + 8 : off + blen - 4]
        if btype == 1:  # interface description
            if len(body) >= 8:
                link, _res, snap = struct.unpack_from(endian + "HHI", body, 0)
                resol, tsoff = _tsresol(body[8:], endian)
                interfaces.append((link, resol, tsoff, snap))
        elif btype in (6, 2):  # enhanced / obsolete packet
            if btype == 6 and len(body) >= 20:
                iface, hi, lo, cap, _orig = struct.unpack_from(endian + "IIIII", body, 0)
                data = body[20 : 20 + cap]
            elif btype == 2 and len(body) >= 20:
                iface, _drops, hi, lo, cap, _orig = struct.unpack_from(endian + "HHIIII", body, 0)
                data = body[20 : 20 + cap]
            else:
                skipped["bad pcapng block"] += 1
                off = nxt
                continue
            if iface >= len(interfaces):
                skipped["pcapng packet without interface"] += 1
            else:
                link, resol, tsoff, _snap = interfaces[iface]
                if link not in _SUPPORTED_LINKS:
                    skipped["unsupported link type"] += 1
                else:
                    last_ts = ((hi << 32) | lo) * resol + tsoff
                    payload = packets.frame(data, link)
                    if payload is not None:
                        yield payload, last_ts
        elif btype == 3:  # simple packet: no time stamp, interface 0
            if interfaces and len(body) >= 4:
                link = interfaces[0][0]
                (orig,) = struct.unpack_from(endian + "I", body, 0)
                data = body[4 : 4 + min(orig, len(body) - 4)]
                payload = packets.frame(data, link)
                if payload is not None:
                    yield payload, last_ts
            else:
                skipped["pcapng packet without interface"] += 1
        off = nxt
    packets.finish()


# --------------------------------------------------------------------------
# detection and the common interface


def detect_framing(p) -> str:
    """``"pcap"``, ``"pcapng"``, ``"final"``, ``"raw"`` or ``"oradis"``;
    AsterixError if the content is none of them."""
    n = len(p)
    if n == 0:
        raise AsterixError("empty file")
    head = bytes(p[:4])
    if head in _PCAP_MAGICS:
        return "pcap"
    if head == _PCAPNG_SHB and n >= 12 and bytes(p[8:12]) in (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d"):
        return "pcapng"
    # the A5A5A5A5 trailer makes a final record hard to fake: two in a row do
    if _rec_ok(p, 0, n, "final") and _rec_chain_ok(p, 0, n, 2, "final", tail_ok=1):
        return "final"
    depth = _detect_depth(n)
    if _chain_ok(p, 0, n, depth, tail_ok=3):
        return "raw"
    if _rec_chain_ok(p, 0, n, depth, "oradis", tail_ok=3):
        return "oradis"
    # damage at the start: the framing that re-synchronises first wins.  A
    # chain cut by, or ending at, the end of the file is evidence only in a
    # small file (in a big one, random lengths reach the end in a few hops).
    window = min(n, _DETECT_WINDOW)
    small = n <= 16384
    tail, min_end = (3, 3) if small else (0, depth)
    best, where = None, n
    fx = _rec_resync(p, 1, n, "final", 2, stop=window, tail_ok=1)
    if fx < n:
        best, where = "final", fx
    cats = KNOWN_CATEGORIES
    for x in range(1, min(window, where)):
        if p[x] in cats and _chain_ok(p, x, n, depth, tail, min_end):
            best, where = "raw", x
            break
    ox = _rec_resync(p, 1, n, "oradis", depth, stop=min(window, where), tail_ok=tail, min_end=min_end)
    if ox < where:
        best, where = "oradis", ox
    if best is None:
        raise AsterixError("not an ASTERIX recording (no raw, final, ORADIS, pcap or pcapng framing found)")
    return best


def _detect_depth(n: int) -> int:
    """Blocks in a row that make an offset believable when detecting.

    A random offset passes the strict block test with probability about
    0.06 x min(1, n / 65536) (category, FRN 1 bit, length that fits), so a
    small file needs fewer blocks in a row for the same confidence: keep the
    expected number of false starts in the search window below 1e-6."""
    p = 0.06 * min(1.0, n / 65536.0)
    window = min(n, _DETECT_WINDOW)
    depth = math.ceil(math.log(1e-6 / max(window, 1)) / math.log(p)) if p > 0 else 3
    return max(3, min(_DETECT_DEPTH, depth))


def _final_payload_ok(p, off: int, n: int) -> bool:
    """The first final record at ``off`` holds a believable block chain."""
    e = _final_end(p, off, n)
    if e < 0:
        return False
    start, end = off + _FINAL_HEADER, e - 4
    return start == end or _chain_ok(p, start, end, _RESYNC_DEPTH)


def iter_chunks(p, framing: str, skipped: Counter) -> Iterator[tuple[object, float | None]]:
    """Yield ``(payload, time)``: the stretches of data blocks in the file.

    ``time`` is the packet time stamp in seconds since 1970 UTC for pcap and
    pcapng (NaN for a pcapng simple packet before any stamped one), the
    record header's time of day in seconds for final, None for raw and
    ORADIS.  A UDP payload may itself be a chain of ORADIS records: see
    :func:`oradis_blocks`.
    """
    if framing == "raw":
        yield p, None
    elif framing in ("final", "oradis"):
        for s, e, t in _iter_records(p, skipped, framing):
            yield p[s:e], t
    elif framing == "pcap":
        yield from _iter_pcap(p, skipped)
    elif framing == "pcapng":
        yield from _iter_pcapng(p, skipped)
    else:  # pragma: no cover - internal misuse
        raise ValueError(framing)
