"""CAT021 records grouped by layout, their fields read column-wise with numpy.

Decoding each record into item dicts (pyasteryx's ``parse_record``) costs
about 45 us per CAT021 record, most of it building dicts of items we do not
read.  ADS-B ground stations send few distinct record layouts, so instead:

* a record's FSPEC octets are its key; the first record with a key has its
  FSPEC decoded by pyasteryx (``parse_fspec``, the UAP of the lean
  specification :mod:`pipeline.asterix.cat021_spec`) into a :class:`Layout`:
  the items present, in order, with the fixed lengths the specification
  gives;
* per record, only the variable-length items (extended, compound,
  repetitive, explicit) are walked, for their lengths only
  (:func:`item_end`: FX bits, REP and length octets, with the lengths their
  pyasteryx specification gives; decoding them into dicts with pyasteryx's
  ``decode_item`` took twice the time, on lean records and on records rich
  in compound items alike); with those lengths every item's offset in the record is known (a
  :class:`Shape`);
* the record's octets are appended to one buffer, with its start and its
  shape's index; at the end, an item's offset in each record is its shape's
  (a table look-up), and each field read is gathered from the buffer for
  all records at once: byte range, bit positions and signedness from the
  pyasteryx field specification (:func:`field_values`).  However many
  layouts a recording has, the work per record stays a few appends.

A block any record of which does not decode (FSPEC or an item past the
block's end, an FRN outside the UAP, a bad explicit length: pyasteryx's
DecodeError) adds nothing, as with ``parse_record``.
"""

from __future__ import annotations

import numpy as np
# pyasteryx at import: this module is loaded only to decode CAT021 (pipeline.asterix.cat021)
from pyasteryx import DecodeError
from pyasteryx.exceptions import InvalidLengthError, TruncatedMessageError, UnsupportedItemError
from pyasteryx.parser import parse_fspec
from pyasteryx.spec.model import COMPOUND, EXPLICIT, EXTENDED, FIXED, REPETITIVE

__all__ = ["Layout", "Shape", "field_values", "item_end", "walk_block"]


class Shape:
    """Records of one layout whose variable-length items have the same lengths.

    ``offsets`` maps each item present to (offset in the record in octets,
    its length in octets); ``index`` is the shape's place in the list of
    shapes it was registered in.  ``skip``, when not None, is the reason
    records of this shape are not kept.
    """

    __slots__ = ("offsets", "length", "index", "skip")

    def __init__(self, offsets: dict, length: int, index: int, skip: str | None):
        self.offsets = offsets
        self.length = length
        self.index = index
        self.skip = skip


class Layout:
    """The items an FSPEC selects: (item spec, fixed length or None) in order.

    ``head`` is the total length of the fixed items before the first variable
    one; ``var`` lists each variable item with the fixed length after it (up
    to the next variable item or the record's end).
    """

    __slots__ = ("items", "head", "var", "shapes", "registry", "skip_of")

    def __init__(self, items: list, registry: list, skip_of):
        self.items = items
        self.registry = registry          # every layout's shapes, in order of appearance
        self.skip_of = skip_of
        self.shapes: dict = {}
        self.var = []
        run, head = 0, None
        for item, length in items:
            if length is None:
                if head is None:
                    head = run
                else:
                    self.var[-1][1] = run
                self.var.append([item, 0])
                run = 0
            else:
                run += length
        if head is None:
            self.head = run
        else:
            self.head = head
            self.var[-1][1] = run
        self.var = tuple((item, tail) for item, tail in self.var)

    def shape(self, fspec_len: int, var_lengths: tuple) -> Shape:
        """The shape of this layout's records with these variable-item lengths."""
        got = self.shapes.get(var_lengths)
        if got is None:
            lengths = iter(var_lengths)
            offsets, pos = {}, fspec_len
            for item, length in self.items:
                length = next(lengths) if length is None else length
                offsets[item.item_id] = (pos, length)
                pos += length
            got = Shape(offsets, pos, len(self.registry), self.skip_of(offsets))
            self.shapes[var_lengths] = got
            self.registry.append(got)
        return got


def item_end(item, data: bytes, pos: int, limit: int) -> int:
    """The end of the variable-length ``item`` (a pyasteryx ``ItemSpec``) at
    ``pos``, from its structure alone (FX bits, the compound item's primary
    subfield, the REP or length octet; lengths from the specification):
    skipping by length, with pyasteryx's errors where its ``decode_item``
    raises them, and nothing decoded."""
    fmt = item.fmt
    if fmt == FIXED:
        end = pos + item.length
    elif fmt == EXTENDED:
        parts, k = item.parts, 0
        while True:                         # beyond the defined extents, the last one repeats
            end = pos + parts[min(k, len(parts) - 1)].length
            if end > limit:
                break
            if not data[end - 1] & 1:
                break
            pos, k = end, k + 1
    elif fmt == REPETITIVE:
        if pos >= limit:
            raise TruncatedMessageError(f"{item.item_id}: no REP octet")
        end = pos + 1 + data[pos] * item.length
    elif fmt == EXPLICIT:
        if pos >= limit:
            raise TruncatedMessageError(f"{item.item_id}: no length octet")
        if data[pos] < 1:
            raise InvalidLengthError(f"{item.item_id} declares length {data[pos]}")
        end = pos + data[pos]
    elif fmt == COMPOUND:
        present, end, base = [], pos, 0
        while True:                         # the primary subfield: 7 presence bits and FX per octet
            if end >= limit:
                raise TruncatedMessageError(f"{item.item_id}: primary subfield past the record end")
            octet = data[end]
            end += 1
            present.extend(base + k for k in range(7) if octet & (0x80 >> k))
            if not octet & 1:
                break
            base += 7
        subfields = item.subfields
        for k in present:
            if k >= len(subfields):
                raise TruncatedMessageError(f"{item.item_id}: subfield {k + 1} is not defined")
            end = item_end(subfields[k], data, end, limit)
    else:
        raise TruncatedMessageError(f"{item.item_id}: unknown item format {fmt!r}")
    if end > limit:
        raise TruncatedMessageError(f"{item.item_id} runs past the end of the record")
    return end


def _layout(spec, key: bytes, registry: list, skip_of) -> Layout:
    frns, _ = parse_fspec(key, 0, len(key))
    items = []
    for frn in frns:
        item_id = spec.item_for_frn(frn)
        if item_id is None or item_id not in spec.items:
            raise UnsupportedItemError(spec.category, frn)
        item = spec.items[item_id]
        items.append((item, item.length if item.fmt == FIXED else None))
    return Layout(items, registry, skip_of)


def walk_block(spec, block: bytes, layouts: dict, shapes: list, skip_of) -> list | None:
    """The records of one data block (``block``, its 3-octet header included):
    a list of (shape, start, end) octet ranges, or None when the block does
    not decode.  ``layouts`` caches the layouts by FSPEC octets, ``shapes``
    lists their shapes (new ones are appended); ``skip_of`` maps a shape's
    item offsets to the reason its records are skipped (or None).
    """
    n = len(block)
    pos = 3
    out = []
    try:
        while pos < n:
            q = pos
            while block[q] & 1:        # FX: another FSPEC octet follows
                q += 1
            q += 1
            key = block[pos:q]
            layout = layouts.get(key)
            if layout is None:
                layout = layouts[key] = _layout(spec, key, shapes, skip_of)
            p = q + layout.head
            if layout.var:
                lengths = []
                for item, tail in layout.var:
                    end = item_end(item, block, p, n)
                    lengths.append(end - p)
                    p = end + tail
                lengths = tuple(lengths)
            else:
                lengths = ()
            if p > n:
                return None
            out.append((layout.shape(q - pos, lengths), pos, p))
            pos = p
    except (DecodeError, IndexError):      # IndexError: an FSPEC running past the block's end
        return None
    return out


def field_values(octets: np.ndarray, pos: np.ndarray, length: int, field) -> np.ndarray:
    """The raw integer values (int64) of a pyasteryx ``FieldSpec`` in the
    ``length``-octet items (or extents) starting at offsets ``pos`` of the
    uint8 array ``octets``.

    ASTERIX numbers an item's bits from 1, the least significant bit of its
    last octet; only the octets holding the field are read.
    """
    lo, hi = (field.bit_to - 1) // 8, (field.bit_from - 1) // 8   # octets from the item's end
    value = np.zeros(len(pos), dtype=np.uint64)
    for k in range(length - 1 - hi, length - lo):
        value = (value << np.uint64(8)) | octets[pos + k]
    width = field.bit_from - field.bit_to + 1
    value = (value >> np.uint64(field.bit_to - 1 - 8 * lo)) & np.uint64((1 << width) - 1)
    value = value.astype(np.int64)
    if field.signed:
        value = np.where(value >= 1 << (width - 1), value - (1 << width), value)
    return value
