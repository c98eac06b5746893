"""Packet-capture containers: classic libpcap and pcapng.

Classic libpcap with micro- or nanosecond time stamps in either byte order;
pcapng with its per-interface time resolution (``if_tsresol``) and offset
(``if_tsoffset``), enhanced, obsolete and simple packet blocks, and several
sections.  Each captured frame goes through :class:`pipeline.asterix.udp.Packets`
to its UDP payload.  Time stamps are returned in seconds since 1970 UTC.

Damage never raises: a record or block that is not well formed is counted
in ``skipped`` and walking resumes where a believable chain of record
headers (or of pcapng blocks) starts.  Only an unusable file header raises
:class:`AsterixError`.  The layouts follow the libpcap and pcapng
specifications; the code is ours.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterator

from pipeline.asterix.blocks import RESYNC_DEPTH
from pipeline.errors import AsterixError
from pipeline.asterix.udp import SUPPORTED_LINKS, Packets

__all__ = ["PCAPNG_BYTE_ORDER_MAGICS", "PCAPNG_SHB", "PCAP_MAGICS", "iter_pcap", "iter_pcapng"]

# file magic -> (struct byte order, seconds per fraction tick)
PCAP_MAGICS = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6),
    b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9),
    b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"  # section header block type
PCAPNG_BYTE_ORDER_MAGICS = (b"\x4d\x3c\x2b\x1a", b"\x1a\x2b\x3c\x4d")  # little, big endian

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

    def chain_ok(self, off: int, depth: int = RESYNC_DEPTH) -> bool:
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


def iter_pcap(p, skipped: Counter) -> Iterator[tuple[bytes, float]]:
    """Yield ``(udp_payload, packet time in seconds since 1970 UTC)`` for a
    classic pcap file.  AsterixError for a cut file header or a link type we
    cannot unwrap; reasons for skipped records go to ``skipped``."""
    n = len(p)
    if n < 24:
        raise AsterixError("truncated pcap header")
    endian, unit = PCAP_MAGICS[bytes(p[:4])]
    link = struct.unpack_from(endian + "I", p, 20)[0] & 0xFFFF
    if link not in SUPPORTED_LINKS:
        raise AsterixError(f"pcap link type {link} is not supported")
    recs = _PcapRecords(p, n, endian, 1_000_000 if unit == 1e-6 else 1_000_000_000)
    header = recs.rec
    packets = Packets(skipped)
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
    """First offset >= ``start`` of a well-formed block followed by another
    (or by the end of the file), else ``n``."""
    for x in range(start, n - 11):
        e = _ng_end(p, x, n, endian)
        if e > 0 and (e == n or _ng_end(p, e, n, endian) != -1):
            return x
    return n


def iter_pcapng(p, skipped: Counter) -> Iterator[tuple[bytes, float]]:
    """Yield ``(udp_payload, packet time in seconds since 1970 UTC)`` for a
    pcapng file.  A simple packet block has no time stamp: it takes the
    previous packet's (NaN before any).  Never raises."""
    n = len(p)
    packets = Packets(skipped)
    endian = "<"
    interfaces: list[tuple[int, float, float, int]] = []  # link, resol, offset, snaplen
    last_ts = float("nan")
    off = 0
    while off < n:
        if bytes(p[off : off + 4]) == PCAPNG_SHB:
            bom = bytes(p[off + 8 : off + 12])
            if bom in PCAPNG_BYTE_ORDER_MAGICS:
                endian = "<" if bom == PCAPNG_BYTE_ORDER_MAGICS[0] else ">"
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
                if link not in SUPPORTED_LINKS:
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

