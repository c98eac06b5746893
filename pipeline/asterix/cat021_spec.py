"""The CAT021 (ADS-B target reports) decoder: pyasteryx with a lean registered specification.

pyasteryx 0.3 bundles CAT021 editions 2.4 and 2.6.  As for CAT048
(:mod:`pipeline.asterix.spec`, where the choice of pyasteryx over libasterix
is argued with figures), we register a variant of its bundled 2.6
specification: the field definitions of the items we do not read are
dropped (their lengths and structure, all the walk needs, are kept) and the
items we read are left as raw integers, scaled with numpy in
:mod:`pipeline.asterix.cat021`.  No item decoding is our own.

The UAP and the layouts of the items read are the same in editions 2.1 to
2.7 (the tests decode records that libasterix encodes in each of them).
Editions 0.2x (pre-2011, another UAP) are not read.

Raw values (ASTERIX units): I021/010 SAC, SIC; I021/080 24-bit address;
I021/071, 073, 077 times of day in 1/128 s; I021/130 latitude/longitude in
180/2^23 deg, I021/131 in 180/2^30 deg (two's complement); I021/140
geometric height in 6.25 ft (two's complement); I021/145 flight level in
1/4 FL (two's complement); I021/090 NUCp_or_NIC (first extent) and NACp
(second extent); I021/210 VN (version number: 0 means the NUCp_or_NIC field
is a NUCp, 1 and 2 mean a NIC).
"""

from __future__ import annotations

import dataclasses

from pipeline.asterix.spec import bare_item, raw_item

__all__ = ["cat021_spec", "LEAN_EDITION"]

# item -> fields read, as raw integers
_USED_FIELDS = {
    "I021/010": ("SAC", "SIC"),
    "I021/080": ("TAddr",),
    "I021/071": ("time_applicability_position",),
    "I021/073": ("time_reception_position",),
    "I021/077": ("time_report_transmission",),
    "I021/130": ("Lat", "Lon"),
    "I021/131": ("Lat", "Lon"),
    "I021/140": ("geometric_height",),
    "I021/145": ("FL",),
    "I021/210": ("VN",),
}
# extended items: (item, extent index) -> fields read
_USED_EXTENT_FIELDS = {
    ("I021/090", 0): ("NUCp_or_NIC",),
    ("I021/090", 1): ("NACp",),
}
LEAN_EDITION = "2.6-radalign"
_lean_spec = None


def _changed(what) -> RuntimeError:
    return RuntimeError(f"pyasteryx's CAT021 specification changed ({what}); this code was written for pyasteryx 0.3")


def cat021_spec():
    """The lean CAT021 specification, registered with pyasteryx (built once)."""
    global _lean_spec
    if _lean_spec is not None:
        return _lean_spec
    from pyasteryx import SpecRegistry
    from pyasteryx.spec import CategorySpec

    base = SpecRegistry.with_bundled().get(21, "2.6")

    def as_raw(field):
        return dataclasses.replace(field, scale=None, encode=None)

    def raw_extended(item):
        if item.fmt != "extended":
            raise _changed(item.item_id)
        parts = []
        for k, part in enumerate(item.parts):
            names = _USED_EXTENT_FIELDS.get((item.item_id, k), ())
            kept = tuple(as_raw(f) for f in part.fields if f.name in names)
            if len(kept) != len(names):
                raise _changed(f"{item.item_id} extent {k + 1} {names}")
            parts.append(dataclasses.replace(part, fields=kept))
        return dataclasses.replace(item, parts=tuple(parts))

    extended = {iid for iid, _ in _USED_EXTENT_FIELDS}
    items = {}
    for iid, item in base.items.items():
        if iid in _USED_FIELDS:
            items[iid] = raw_item(item, _USED_FIELDS[iid], "CAT021")
        elif iid in extended:
            items[iid] = raw_extended(item)
        else:
            items[iid] = bare_item(item)
    missing = (set(_USED_FIELDS) | extended) - set(items)
    if missing:
        raise _changed(sorted(missing))
    _lean_spec = CategorySpec(category=21, name=base.name, edition=LEAN_EDITION, uap=base.uap, items=items)
    return _lean_spec
