"""From captured link-layer frames to UDP payloads.

Link layers (pcap ``LINKTYPE_*`` values): Ethernet (with 802.1Q/802.1ad
tags), Linux cooked capture v1/v2, BSD loopback and null, raw IPv4/IPv6.
IPv4 fragments are reassembled; IPv6 fragments are not (counted).  The UDP
payload is taken as one datagram of data blocks.  Nothing here raises:
frames that carry no UDP payload are counted in ``skipped``.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["SUPPORTED_LINKS", "Packets"]

_LINK_NULL = 0
_LINK_ETHERNET = 1
_LINK_RAW = (101, 12, 14)
_LINK_IPV4 = 228
_LINK_IPV6 = 229
_LINK_SLL = 113
_LINK_SLL2 = 276
_LINK_LOOP = 108
SUPPORTED_LINKS = frozenset(
    {_LINK_NULL, _LINK_ETHERNET, _LINK_IPV4, _LINK_IPV6, _LINK_SLL, _LINK_SLL2, _LINK_LOOP, *_LINK_RAW}
)


class Packets:
    """Turns link-layer frames into UDP payloads (with IPv4 reassembly).

    One per capture: fragments are kept across frames until their datagram
    is whole; call :meth:`finish` at the end to count the incomplete ones.
    """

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
        if link == _LINK_SLL:           # Linux cooked v1: 16-byte header, protocol at 14
            return self._cooked(d, 16, 14)
        if link == _LINK_SLL2:          # Linux cooked v2: 20-byte header, protocol at 0
            return self._cooked(d, 20, 0)
        self.skipped["unsupported link type"] += 1
        return None

    def _cooked(self, d, header: int, proto_at: int):
        """The IP packet behind a Linux cooked-capture header, or None (counted)."""
        if len(d) < header:
            self.skipped["truncated packet"] += 1
            return None
        et = (d[proto_at] << 8) | d[proto_at + 1]
        if et not in (0x0800, 0x86DD):
            self.skipped["non-IP packet"] += 1
            return None
        return d[header:]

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
        """Count (and drop) the datagrams still missing fragments."""
        if self.fragments:
            self.skipped["incomplete IP fragments"] += len(self.fragments)
            self.fragments.clear()
