"""ASTERIX data blocks: find them in a byte range and walk over damage.

A data block is a ``CAT`` octet, a 2-octet big-endian ``LEN`` that counts
the 3 header octets, and records.  This module knows nothing about what is
inside the records; it only finds the blocks.  All offsets are byte offsets
into the buffer given (bytes, memoryview or mmap); ``n`` is the end of the
range looked at (exclusive).

A data block is *believable* when its category is a known one, its length
fits, and its first record's FSPEC announces FRN 1 (the data source
identifier, first in nearly every UAP); a chain is several such blocks in a
row.  After damage, walking resumes at the next offset where a believable
chain of :data:`RESYNC_DEPTH` blocks starts.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

__all__ = [
    "KNOWN_CATEGORIES",
    "RESYNC_DEPTH",
    "block_end",
    "chain_ok",
    "iter_blocks",
    "strict_end",
]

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

# How many well-formed blocks (or records, or pcap records) in a row, or a
# run ending exactly at the end of the buffer, make an offset believable
# during a walk.  Detection asks for more: see pipeline.asterix.framing.
RESYNC_DEPTH = 4


def block_end(p, off: int, n: int) -> int:
    """End offset of a plausible block header at ``off`` (lenient: any
    non-zero category, a length of at least 3 that fits in ``n``), or -1."""
    if off + 3 > n:
        return -1
    ln = (p[off + 1] << 8) | p[off + 2]
    if p[off] == 0 or ln < 3 or off + ln > n:
        return -1
    return off + ln


def strict_end(p, off: int, n: int) -> int:
    """Like :func:`block_end`, but the category must be known and the first
    record's FSPEC must announce FRN 1 (the data source identifier, first in
    nearly every UAP)."""
    end = block_end(p, off, n)
    if end < 0 or p[off] not in KNOWN_CATEGORIES:
        return -1
    if end > off + 3 and not p[off + 3] & 0x80:
        return -1
    return end


def chain_ok(p, off: int, n: int, depth: int, tail_ok: int = 0, min_end: int = 1) -> bool:
    """``depth`` strict blocks in a row from ``off``, or at least ``min_end``
    ending exactly at ``n`` (or, with ``tail_ok`` > 0, at least that many
    ending in a block that the end of the buffer cuts)."""
    for i in range(depth):
        end = strict_end(p, off, n)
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
    if strict_end(p, off, n) > 0:
        return True
    e = block_end(p, off, n)
    return e > 0 and (e == n or strict_end(p, e, n) > 0)


def _resync(p, start: int, n: int, depth: int = RESYNC_DEPTH) -> int:
    """First offset >= ``start`` where a believable chain starts, else ``n``."""
    cats = KNOWN_CATEGORIES
    for x in range(start, n - 2):
        if p[x] in cats and chain_ok(p, x, n, depth, tail_ok=2):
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
        e = block_end(p, off, n)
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
