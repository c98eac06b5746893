"""CAT021 decoding by record layout: records of many layouts in one recording, each
column against the values libasterix encoded and against pyasteryx's own per-record
decoding (bundled 2.6 specification) of the same bytes."""
from __future__ import annotations

import datetime as dt
from collections import Counter

import numpy as np
import pyarrow as pa
import pytest
from pyasteryx import Decoder

from adsb_fixtures import cat021, mixed_cat021_records
from pipeline.asterix import read_asterix
from pipeline.asterix.cat021 import ADSB_SCHEMA, RawAdsb, build_table, decode_block
from pipeline.asterix.cat021_spec import cat021_spec

SITES = pa.table({"radar_id": ["A"], "sac": [25], "sic": [1]})
DAY = dt.date(2026, 1, 15)
DAY_US = (DAY - dt.date(1970, 1, 1)).days * 86_400_000_000
_TIMES = ("071", "073", "077")


def _blocks(records, values, edition, rng):
    """Data blocks of 1 to 12 records or more; the fourth cut short by 3 octets
    (its length octets fixed), so that its last record runs past its end.
    Each block after the first starts with a record carrying I021/010 (as
    ground stations send them): the framing knows a block by it."""
    spec = cat021(edition)
    blocks, kept, i = [], [], 0
    while i < len(records):
        j = min(i + int(rng.integers(1, 13)), len(records))
        while j < len(records) and "sac" not in values[j]:
            j += 1
        data = spec.create(records[i:j]).unparse().to_bytes()
        if len(blocks) == 3:
            data = data[:1] + (len(data) - 3).to_bytes(2, "big") + data[3:-3]
        else:
            kept.extend(range(i, j))
        blocks.append(data)
        i = j
    return blocks, kept


def _expected(v: dict) -> dict | str:
    """The adsb_reports row of one record's raw values, or why it is skipped."""
    if "addr" not in v:
        return "CAT021 record without I021/080"
    if "pos" not in v:
        return "CAT021 record without a position (I021/130/131)"
    source = next((t for t in _TIMES if t in v), None)
    if source is None:
        return "CAT021 record without a time (I021/071/073/077)"
    lsb = 180.0 / 2**30 if v["pos"] == "131" else 180.0 / 2**23
    is_nic = v["vn"] >= 1 if "vn" in v else "nacp" in v
    hgt = v.get("hgt")
    return {
        "aircraft_id": f"{v['addr']:06X}",
        "time_us": DAY_US + (v[source] * 15625 + 1) // 2,
        "lat_deg": v["lat"] * lsb, "lon_deg": v["lon"] * lsb,
        "geometric_altitude_m": None if hgt in (None, 0x7FFF) else hgt * 6.25 * 0.3048,
        "pressure_altitude_ft": None if "fl" not in v else v["fl"] * 25.0,
        "nacp": v.get("nacp"),
        "nic": v.get("nuc") if is_nic else None,
        "nucp": None if is_nic else v.get("nuc"),
        "sac": v.get("sac"), "sic": v.get("sic"),
        "time_source": source,
    }


@pytest.mark.parametrize("edition", ["Cat_021_2_4", "Cat_021_2_6"])
def test_mixed_layouts_equal_the_encoded_values(tmp_path, edition):
    rng = np.random.default_rng(11)
    records, values = mixed_cat021_records(160, seed=7, edition=edition)
    blocks, in_good_blocks = _blocks(records, values, edition, rng)
    path = tmp_path / "mixed.ast"
    path.write_bytes(b"".join(blocks))
    res = read_asterix(path, SITES, DAY)

    expected = [_expected(values[i]) for i in in_good_blocks]
    rows = [e for e in expected if isinstance(e, dict)]
    reasons = [e for e in expected if isinstance(e, str)]
    assert len(rows) > 100 and len(set(reasons)) == 3          # the fixture covers each case
    want_skipped = {r: reasons.count(r) for r in set(reasons)}
    want_skipped["undecodable CAT021 block"] = 1
    assert res.skipped == want_skipped
    assert res.stats["CAT021 records"] == len(in_good_blocks)
    assert res.adsb.schema == ADSB_SCHEMA and res.adsb.num_rows == len(rows)
    got = res.adsb.to_pydict()
    got["time_us"] = res.adsb.column("time").cast(pa.int64()).to_pylist()
    for name in ("aircraft_id", "time_us", "lat_deg", "lon_deg", "pressure_altitude_ft", "nacp", "nic", "nucp",
                 "sac", "sic", "time_source"):
        assert got[name] == [r[name] for r in rows], name
    want_h = [r["geometric_altitude_m"] for r in rows]
    assert [h is None for h in got["geometric_altitude_m"]] == [h is None for h in want_h]
    assert np.allclose([h for h in got["geometric_altitude_m"] if h is not None],
                       [h for h in want_h if h is not None], rtol=0, atol=1e-9)
    # the layouts really vary: FSPECs, 040 and 090 extents, 130 and 131, each time item
    assert {r["time_source"] for r in rows} == set(_TIMES)
    assert len({tuple(sorted(values[i])) for i in in_good_blocks}) > 50


def test_mixed_layouts_equal_pyasteryx_per_record():
    """Every kept record's values equal those of pyasteryx's Decoder (bundled 2.6
    specification, its own scaling) on the same bytes, record by record."""
    rng = np.random.default_rng(12)
    records, values = mixed_cat021_records(120, seed=8)
    blocks, _ = _blocks(records, values, "Cat_021_2_6", rng)
    good = blocks[:3] + blocks[4:]
    raw, skipped = RawAdsb(), Counter()
    for b in good:
        assert decode_block(cat021_spec(), b, 0, len(b), float("nan"), raw, skipped)
    assert not decode_block(cat021_spec(), blocks[3], 0, len(blocks[3]), float("nan"), raw, skipped)
    ours = build_table(raw, "raw", DAY, skipped, {}, float("nan")).to_pylist()

    theirs = []
    for m in Decoder().decode(b"".join(good)):
        it = m.items
        pos = it.get("I021/131") or it.get("I021/130")
        source = next((t for t in _TIMES if f"I021/{t}" in it), None)
        if "I021/080" not in it or pos is None or source is None:
            continue
        theirs.append((it["I021/080"]["TAddr"], next(iter(it[f"I021/{source}"].values())), source, pos["Lat"],
                       pos["Lon"], it.get("I021/140", {}).get("geometric_height"), it.get("I021/145", {}).get("FL"),
                       it.get("I021/090", {}).get("NACp"), it.get("I021/010", {}).get("SIC")))
    assert len(ours) == len(theirs) > 80
    day0 = dt.datetime.combine(DAY, dt.time(), dt.timezone.utc)
    for r, (addr, tod_s, source, lat, lon, hgt_ft, fl, nacp, sic) in zip(ours, theirs):
        assert (r["aircraft_id"], r["time_source"], r["nacp"], r["sic"]) == (addr, source, nacp, sic)
        assert (r["time"] - day0).total_seconds() == pytest.approx(tod_s, abs=1e-6)   # us rounding
        assert r["lat_deg"] == pytest.approx(lat, abs=1e-12) and r["lon_deg"] == pytest.approx(lon, abs=1e-12)
        if r["geometric_altitude_m"] is not None:
            assert r["geometric_altitude_m"] / 0.3048 == pytest.approx(hgt_ft, abs=1e-9)
        assert r["pressure_altitude_ft"] == (None if fl is None else pytest.approx(fl * 100.0, abs=1e-9))


def test_record_walk_agrees_with_pyasteryx_on_every_cut():
    """Each block cut at every length (its length octets fixed): the layout walk
    finds the records pyasteryx's parse_record finds, and refuses the blocks it refuses."""
    from pipeline.asterix.cat021_layout import walk_block
    from pipeline.asterix.decode import parse_block
    from pyasteryx.parser import parse_record

    records, _ = mixed_cat021_records(24, seed=9)
    spec, lean = cat021("Cat_021_2_6"), cat021_spec()
    refused = 0
    for i in range(0, 24, 6):
        whole = spec.create(records[i:i + 6]).unparse().to_bytes()
        for cut in range(4, len(whole) + 1):
            data = whole[:1] + cut.to_bytes(2, "big") + whole[3:cut]
            ours = walk_block(lean, data, {}, [], lambda offsets: None)
            if parse_block(lean, data, 0, len(data)) is None:
                assert ours is None, cut
                refused += 1
                continue
            ends, pos = [], 3
            while pos < len(data):
                pos = parse_record(lean, data, pos, len(data))[1]
                ends.append(pos)
            assert ours is not None and [e for _, _, e in ours] == ends, cut
    assert refused > 100
