"""CAT048 records to raw item values: the decoding walk over a recording.

:func:`decode_records` walks the chunks and data blocks that
:mod:`pipeline.asterix.framing` finds, decodes each CAT048 block with the
lean pyasteryx specification (:mod:`pipeline.asterix.spec`) and gathers, per
record, the raw integers of the items the plot table needs, in ASTERIX
units; :mod:`pipeline.asterix.columns` scales them into columns.  Values are
appended to typed arrays, not Python lists of dicts: this loop is the
reader's hot path (tens of thousands of records per second).

Skipped, counted in ``skipped`` (reason -> count): blocks of other
categories (``"unknown category N"``), a CAT048 block that does not decode
(``"undecodable CAT048 block"``, or ``"bad length"`` when the framing said
its length did not lead to the next block), a record without I048/010,
I048/140 or I048/040.  The framing's own reasons are counted there too; in a
capture, a UDP payload in which no data block was found counts once as
``"non-ASTERIX UDP payload"`` instead of its garbage bytes.
"""

from __future__ import annotations

from array import array
from collections import Counter
from dataclasses import dataclass, field

from pipeline.errors import AsterixError
from pipeline.asterix.framing import iter_blocks, iter_chunks, oradis_blocks
from pipeline.asterix.spec import cat048_spec

__all__ = ["NO_020", "RawRecords", "decode_records", "parse_block"]

# I048/020 is kept as one code, TYP | SIM << 3 | RAB << 4 | TST << 5 (0..63);
# this code marks a record without I048/020.
NO_020 = 64


def _ints() -> array:
    return array("i")


@dataclass
class RawRecords:
    """Raw item values of the CAT048 records kept, one entry per record.

    Missing optional items are marked in-band (arrays of C ints cannot hold
    None): -32768 for ``fl``, -1 for ``m3a``, ``tn``, ``addr`` (all real
    values are non-negative or, for FL, above -32768), :data:`NO_020` for
    ``typ``.
    """

    src: array = field(default_factory=_ints)  # I048/010 as SAC << 8 | SIC
    tod: array = field(default_factory=_ints)  # I048/140 time of day, 1/128 s
    rho: array = field(default_factory=_ints)  # I048/040 RHO, 1/256 NM
    theta: array = field(default_factory=_ints)  # I048/040 THETA, 360/2^16 deg
    fl: array = field(default_factory=_ints)  # I048/090 flight level, 1/4 FL (25 ft)
    m3a: array = field(default_factory=_ints)  # I048/070 Mode 3/A code (12 bits)
    tn: array = field(default_factory=_ints)  # I048/161 track number
    addr: array = field(default_factory=_ints)  # I048/220 Mode S address (24 bits)
    typ: array = field(default_factory=lambda: array("b"))  # I048/020 code, see NO_020
    # per record, its chunk's time: the packet time stamp in seconds since
    # 1970 UTC (pcap, pcapng), the final record's time of day in seconds
    # (final), NaN (raw, ORADIS, or a pcapng packet without a stamp)
    ref: array = field(default_factory=lambda: array("d"))
    first_stamp: float = float("nan")  # time stamp of a capture's first packet, s since 1970


def parse_block(spec, payload, s: int, e: int) -> list[dict] | None:
    """The item dicts of the records of the data block ``payload[s:e]`` (its
    3-octet header skipped), or None when the block does not decode."""
    from pyasteryx import DecodeError
    from pyasteryx.parser import parse_record

    messages = []
    pos = s + 3
    try:
        while pos < e:
            m, pos = parse_record(spec, payload, pos, e)
            messages.append(m.items)
    except DecodeError:
        return None
    return messages


def decode_records(buf, framing: str, skipped: Counter, adsb=None) -> tuple[RawRecords, dict[str, int]]:
    """Decode the CAT048 records of a recording already framed as ``framing``.

    With ``adsb`` (a :class:`pipeline.asterix.cat021.RawAdsb`), CAT021 blocks
    are decoded into it (:func:`pipeline.asterix.cat021.decode_block`) instead
    of being skipped as an unknown category.

    Returns the raw values and the counts seen (``"data blocks"``,
    ``"CAT048 blocks"``, ``"CAT048 records"``, and ``"UDP payloads"``,
    ``"ORADIS-wrapped UDP payloads"`` or ``"final records"`` / ``"oradis
    records"`` by framing).  Raises AsterixError (message without the file
    name) when a capture holds no ASTERIX at all, or another framing no data
    block.
    """
    spec = cat048_spec()
    spec21 = None
    if adsb is not None:
        from pipeline.asterix.cat021 import decode_block
        from pipeline.asterix.cat021_spec import cat021_spec
        spec21 = cat021_spec()
    n_cat021_blocks = 0
    raw = RawRecords()
    # local names, not attribute look-ups: the loop below runs once per record
    src_a, tod_a, rho_a, theta_a = raw.src, raw.tod, raw.rho, raw.theta
    fl_a, m3a_a, tn_a, addr_a, typ_a = raw.fl, raw.m3a, raw.tn, raw.addr, raw.typ
    ref_a = raw.ref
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
                if cat == 21 and spec21 is not None:
                    n_cat021_blocks += 1
                    if not decode_block(spec21, payload, s, e, ref, adsb, skipped):
                        skipped["bad length" if suspect else "undecodable CAT021 block"] += 1
                    continue
                skipped[f"unknown category {cat}"] += 1
                continue
            n_cat048_blocks += 1
            messages = parse_block(spec, payload, s, e)
            if messages is None:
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
                    NO_020 if d is None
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
    if n_cat021_blocks:
        stats["CAT021 blocks"] = n_cat021_blocks
        stats["CAT021 records"] = adsb.records
    if packets:
        stats["UDP payloads"] = n_chunks
        if n_oradis:
            stats["ORADIS-wrapped UDP payloads"] = n_oradis
    elif framing in ("final", "oradis"):
        stats[f"{framing} records"] = n_chunks
    raw.first_stamp = first_stamp
    return raw, stats
