"""CAT021 records grouped by layout, their fields read column-wise with numpy.

Decoding each record into item dicts (pyasteryx's ``parse_record``) costs
about 50 us per CAT021 record, most of it building dicts of items we do not
read.  ADS-B ground stations send few distinct record layouts, so instead:

* a record's FSPEC octets are its key; the first record with a key has its
  FSPEC decoded by pyasteryx (``parse_fspec``, the UAP of the lean
  specification :mod:`pipeline.asterix.cat021_spec`) into a :class:`Layout`:
  the items present, in order, with the fixed lengths the specification
  gives;
* per record, only the variable-length items (extended, compound,
  repetitive, explicit) are walked, by pyasteryx's ``decode_item`` on their
  specification, for their lengths; with those lengths every item's offset
  in the record is known (a :class:`Shape`);
* the record's octets are appended to its shape's buffer (records of a
  shape have one length), so that at the end each shape's records are an
  (n, length) uint8 array, and each field read is a column of it: byte
  range, bit positions and signedness from the pyasteryx field
  specification (:func:`field_values`).

A block any record of which does not decode (FSPEC or an item past the
block's end, an FRN outside the UAP, a bad explicit length: pyasteryx's
DecodeError) adds nothing, as with ``parse_record``.
"""

from __future__ import annotations

from array import array

import numpy as np

__all__ = ["Layout", "Shape", "field_values", "walk_block"]


class Shape:
    """Records of one layout whose variable-length items have the same lengths.

    ``offsets`` maps each item present to (offset in the record in octets,
    its length in octets); ``buf`` holds the records' octets back to back,
    ``seq`` their indices among the records kept (the output row order).
    ``skip``, when not None, is the reason records of this shape are not kept.
    """

    __slots__ = ("offsets", "length", "buf", "seq", "skip")

    def __init__(self, offsets: dict, length: int, skip: str | None):
        self.offsets = offsets
        self.length = length
        self.skip = skip
        self.buf = bytearray()
        self.seq = array("q")

    def rows(self) -> np.ndarray:
        """The records as an (n, length) uint8 array (a view of ``buf``)."""
        return np.frombuffer(self.buf, dtype=np.uint8).reshape(-1, self.length)


class Layout:
    """The items an FSPEC selects: (item spec, fixed length or None) in order.

    ``head`` is the total length of the fixed items before the first variable
    one; ``var`` lists each variable item with the fixed length after it (up
    to the next variable item or the record's end).
    """

    __slots__ = ("items", "head", "var", "shapes", "skip_of")

    def __init__(self, items: list, skip_of):
        self.items = items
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
            got = self.shapes[var_lengths] = Shape(offsets, pos, self.skip_of(offsets))
        return got


def _layout(spec, key: bytes, skip_of) -> Layout:
    from pyasteryx.exceptions import UnsupportedItemError
    from pyasteryx.parser import parse_fspec
    from pyasteryx.spec.model import FIXED

    frns, _ = parse_fspec(key, 0, len(key))
    items = []
    for frn in frns:
        item_id = spec.item_for_frn(frn)
        if item_id is None or item_id not in spec.items:
            raise UnsupportedItemError(spec.category, frn)
        item = spec.items[item_id]
        items.append((item, item.length if item.fmt == FIXED else None))
    return Layout(items, skip_of)


def walk_block(spec, block: bytes, layouts: dict, skip_of) -> list | None:
    """The records of one data block (``block``, its 3-octet header included):
    a list of (shape, start, end) octet ranges, or None when the block does
    not decode.  ``layouts`` caches the layouts by FSPEC octets; ``skip_of``
    maps a shape's item offsets to the reason its records are skipped (or
    None).
    """
    from pyasteryx import DecodeError
    from pyasteryx.parser.items import decode_item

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
                layout = layouts[key] = _layout(spec, key, skip_of)
            p = q + layout.head
            if layout.var:
                lengths = []
                for item, tail in layout.var:
                    _, end = decode_item(item, block, p, n)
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


def field_values(rows: np.ndarray, offset: int, length: int, field) -> np.ndarray:
    """The raw integer values (int64) of a pyasteryx ``FieldSpec`` in a
    ``length``-octet item (or extent) at ``offset`` of each row of ``rows``.

    ASTERIX numbers an item's bits from 1, the least significant bit of its
    last octet; only the octets holding the field are read.
    """
    lo, hi = (field.bit_to - 1) // 8, (field.bit_from - 1) // 8   # octets from the item's end
    first, last = offset + length - 1 - hi, offset + length - 1 - lo
    value = np.zeros(rows.shape[0], dtype=np.uint64)
    for k in range(first, last + 1):
        value = (value << np.uint64(8)) | rows[:, k]
    width = field.bit_from - field.bit_to + 1
    value = (value >> np.uint64(field.bit_to - 1 - 8 * lo)) & np.uint64((1 << width) - 1)
    value = value.astype(np.int64)
    if field.signed:
        value = np.where(value >= 1 << (width - 1), value - (1 << width), value)
    return value
