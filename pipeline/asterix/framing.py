"""Framing of ASTERIX recordings: find the data blocks inside a file.

This module and the ones it draws on know nothing about what is inside a
data block; they only find the blocks.  These framings are recognised from
the content (never from the file name):

``raw``
    Data blocks back to back (``CAT`` octet, 2-octet big-endian ``LEN`` that
    counts the 3 header octets, records).  No time stamps.
``final``
    Each stretch of data blocks is wrapped in a record with an 8-octet header
    (holding a time of day in 1/100 s, no calendar date) and a trailer of
    four ``0xA5`` octets.
``oradis``
    Each data block preceded by a 6-octet header.  Also recognised inside UDP
    payloads.
``pcap`` / ``pcapng``
    Packet captures of the UDP feed; the UDP payload is taken as one
    datagram of data blocks.

The layers, each in its own module:

* :mod:`pipeline.asterix.blocks`: data blocks in a byte range, walking over
  damage;
* :mod:`pipeline.asterix.records`: the final and ORADIS record framings;
* :mod:`pipeline.asterix.pcap`: pcap and pcapng containers;
* :mod:`pipeline.asterix.udp`: link layer, IPv4/IPv6 and UDP unwrapping,
  IPv4 reassembly;
* this module: detecting the framing from the content and the common
  interface, :func:`iter_chunks`.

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
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator

from pipeline.asterix.blocks import KNOWN_CATEGORIES, chain_ok, iter_blocks
from pipeline.errors import AsterixError
from pipeline.asterix.pcap import PCAP_MAGICS, PCAPNG_BYTE_ORDER_MAGICS, PCAPNG_SHB, iter_pcap, iter_pcapng
from pipeline.asterix.records import iter_records, oradis_blocks, record_chain_ok, record_ok, record_resync

__all__ = [
    "AsterixError",
    "KNOWN_CATEGORIES",
    "detect_framing",
    "iter_blocks",
    "iter_chunks",
    "oradis_blocks",
]

# Most blocks in a row that detection asks for (in a big file; see
# _detect_depth), and the garbage allowed before the first believable block.
_DETECT_DEPTH = 8
_DETECT_WINDOW = 64 * 1024


def detect_framing(p) -> str:
    """``"pcap"``, ``"pcapng"``, ``"final"``, ``"raw"`` or ``"oradis"``;
    AsterixError if the content is none of them."""
    n = len(p)
    if n == 0:
        raise AsterixError("empty file")
    head = bytes(p[:4])
    if head in PCAP_MAGICS:
        return "pcap"
    if head == PCAPNG_SHB and n >= 12 and bytes(p[8:12]) in PCAPNG_BYTE_ORDER_MAGICS:
        return "pcapng"
    # the A5A5A5A5 trailer makes a final record hard to fake: two in a row do
    if record_ok(p, 0, n, "final") and record_chain_ok(p, 0, n, 2, "final", tail_ok=1):
        return "final"
    depth = _detect_depth(n)
    if chain_ok(p, 0, n, depth, tail_ok=3):
        return "raw"
    if record_chain_ok(p, 0, n, depth, "oradis", tail_ok=3):
        return "oradis"
    # damage at the start: the framing that re-synchronises first wins.  A
    # chain cut by, or ending at, the end of the file is evidence only in a
    # small file (in a big one, random lengths reach the end in a few hops).
    window = min(n, _DETECT_WINDOW)
    small = n <= 16384
    tail, min_end = (3, 3) if small else (0, depth)
    best, where = None, n
    fx = record_resync(p, 1, n, "final", 2, stop=window, tail_ok=1)
    if fx < n:
        best, where = "final", fx
    cats = KNOWN_CATEGORIES
    for x in range(1, min(window, where)):
        if p[x] in cats and chain_ok(p, x, n, depth, tail, min_end):
            best, where = "raw", x
            break
    ox = record_resync(p, 1, n, "oradis", depth, stop=min(window, where), tail_ok=tail, min_end=min_end)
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
        for s, e, t in iter_records(p, skipped, framing):
            yield p[s:e], t
    elif framing == "pcap":
        yield from iter_pcap(p, skipped)
    elif framing == "pcapng":
        yield from iter_pcapng(p, skipped)
    else:  # pragma: no cover - internal misuse
        raise ValueError(framing)
