"""The CAT048 decoder: pyasteryx with a lean registered specification.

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
numpy, in :mod:`pipeline.asterix.columns`).  No item decoding is our own.
With it read_asterix runs, end to end into an Arrow table, at
51,000-58,000 records/s on the real records (about 42,000 from the real
capture, one or two records per UDP packet) and 74,000-89,000 on simulated
ones; read_many over 4 files with 2 processes reached 110,000-134,000.  The
CAT048 record layout is the same in editions 1.21 to 1.32: the tests decode
records carrying every item of every edition libasterix has.  Pin pyasteryx
to 0.3.x; the variant checks that the fields it uses are still there and
fails loudly if not.

Field values are the raw integers of the items (ASTERIX units: I048/140
ToD in 1/128 s, I048/040 RHO in 1/256 NM and THETA in 360/2^16 deg,
I048/090 FL in 1/4 FL, I048/070 Mode 3/A as a 12-bit code, I048/220 a
24-bit address).  pyasteryx is imported only when a decoder is built, so
that importing the reader costs nothing to users without ASTERIX files.
"""

from __future__ import annotations

import dataclasses

__all__ = ["bare_item", "cat048_decoder", "cat048_spec", "raw_item"]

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


def bare_item(item):
    """``item`` without field definitions: its lengths and structure, all the
    record walk needs, and nothing decoded."""
    return dataclasses.replace(
        item,
        fields=(),
        parts=tuple(dataclasses.replace(p, fields=()) for p in item.parts),
        subfields=tuple(bare_item(s) for s in item.subfields),
    )


def raw_item(item, names, category: str):
    """Fixed-length ``item`` reduced to the fields ``names``, each read as a raw
    integer (no scale, no hex/octal text); RuntimeError if pyasteryx's bundled
    specification no longer has them."""
    by_name = {f.name: f for f in item.fields}
    missing = [n for n in names if n not in by_name]
    if missing or item.fmt != "fixed":
        raise RuntimeError(
            f"pyasteryx's {category} specification changed ({item.item_id} {missing}); "
            "this code was written for pyasteryx 0.3"
        )
    fields = tuple(dataclasses.replace(by_name[n], scale=None, encode=None) for n in names)
    return dataclasses.replace(item, fields=fields)


def cat048_decoder():
    """A pyasteryx Decoder for the lean CAT048 specification (raises on a
    record that does not decode)."""
    from pyasteryx import Decoder, SpecRegistry

    return Decoder(registry=SpecRegistry([cat048_spec()]), editions={48: _LEAN_EDITION}, on_error="raise")


def cat048_spec():
    """The lean CAT048 specification, registered with pyasteryx (built once)."""
    global _lean_spec
    if _lean_spec is not None:
        return _lean_spec
    from pyasteryx import SpecRegistry
    from pyasteryx.spec import CategorySpec, ExtentSpec, ItemSpec

    base = SpecRegistry.with_bundled().get(48, "1.21")

    items = {}
    for iid, item in base.items.items():
        items[iid] = raw_item(item, _USED_FIELDS[iid], "CAT048") if iid in _USED_FIELDS else bare_item(item)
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
