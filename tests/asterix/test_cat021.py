"""CAT021 decoding: libasterix-encoded records of every 2.x edition, and the real sample."""
from __future__ import annotations

import datetime as dt
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from conftest import SHARED
from adsb_fixtures import cat021, encode_cat021_blocks, quantise_adsb, simulate_reports, write_cat021
from pipeline.asterix import read_asterix
from pipeline.asterix.cat021 import ADSB_SCHEMA, RawAdsb, build_table, decode_block
from pipeline.asterix.cat021_spec import cat021_spec

# shared/ beside the checkout (as CI lays it), else the machine's copy (a worktree elsewhere)
SAMPLES = next((p for p in (SHARED / "samples" / "asterix", Path("/work/shared/samples/asterix")) if p.exists()),
               SHARED / "samples" / "asterix")
SITES = pa.table({"radar_id": ["A"], "sac": [25], "sic": [1]})
DAY = dt.date(2026, 1, 15)
START_S = dt.datetime(2026, 1, 15, 10, tzinfo=dt.timezone.utc).timestamp()


def check_values(table: pa.Table, reports: pa.Table, high_res: bool = True):
    """Every decoded value equals the encoded quantised one, in time order."""
    q = quantise_adsb(reports, high_res)
    order = np.argsort(q["t_us"], kind="stable")
    got = table.to_pydict()
    assert table.num_rows == reports.num_rows
    ids = reports.column("aircraft_id").to_pylist()
    assert got["aircraft_id"] == [ids[i] for i in order]
    t_us = table.column("time").cast(pa.int64()).to_numpy()
    expect_us = q["day"][order] * 86_400_000_000 + (q["tod128"][order] * 15625 + 1) // 2
    assert np.array_equal(t_us, expect_us)
    assert np.allclose(got["lat_deg"], q["lat"][order] * q["deg_lsb"], rtol=0, atol=1e-12)
    assert np.allclose(got["lon_deg"], q["lon"][order] * q["deg_lsb"], rtol=0, atol=1e-12)
    assert np.allclose(got["geometric_altitude_m"], q["hgt"][order] * 6.25 * 0.3048, rtol=0, atol=1e-9)
    assert np.allclose(got["pressure_altitude_ft"], q["fl4"][order] * 25.0, rtol=0, atol=0)
    assert got["nacp"] == [reports.column("nacp")[int(i)].as_py() for i in order]
    assert got["nic"] == [reports.column("nic")[int(i)].as_py() for i in order]
    assert set(got["nucp"]) == {None}
    # and the real values to within the LSBs
    assert np.allclose(got["lat_deg"], reports.column("lat_deg").to_numpy()[order], atol=q["deg_lsb"])
    assert np.allclose(got["geometric_altitude_m"], reports.column("geometric_altitude_m").to_numpy()[order],
                       atol=6.25 * 0.3048 / 2 + 1e-9)


@pytest.mark.parametrize("edition", ["Cat_021_2_1", "Cat_021_2_2", "Cat_021_2_3", "Cat_021_2_4",
                                     "Cat_021_2_5", "Cat_021_2_6", "Cat_021_2_7"])
def test_every_2x_edition(tmp_path, edition):
    reports = simulate_reports(60, seed=3, start_s=START_S)
    path = write_cat021(tmp_path / "a.ast", reports, "raw", edition=edition)
    res = read_asterix(path, SITES, DAY)
    assert res.skipped == {} and res.stats["CAT021 records"] == 60
    assert res.adsb.schema == ADSB_SCHEMA
    check_values(res.adsb, reports)
    assert set(res.adsb.column("time_source").to_pylist()) == {"071"}


def test_low_resolution_position_and_reception_time_in_a_pcap(tmp_path):
    reports = simulate_reports(50, seed=4, start_s=START_S)
    path = write_cat021(tmp_path / "a.pcap", reports, "pcap", high_res=False, time_item="073")
    res = read_asterix(path, SITES)            # the date from the packet time stamps
    check_values(res.adsb, reports, high_res=False)
    assert set(res.adsb.column("time_source").to_pylist()) == {"073"}


def test_nuc_field_is_nucp_for_version_0_and_records_without_items_are_counted():
    spec = cat021("Cat_021_2_6")
    base = {"010": (("SAC", 1), ("SIC", 2)), "040": ((("ATP", 1), ("ARC", 1), 0, 0, None),),
            "080": 0xABCDEF, "071": 128 * 3600, "131": (("LAT", 1 << 28), ("LON", -(1 << 28))),
            "090": ((("NUCRNACV", 0), ("NUCPNIC", 7), None),)}
    v0 = dict(base, **{"210": (0, ("VNS", 0), ("VN", 0), ("LTT", 2))})
    no_version = dict(base)
    no_addr = {k: v for k, v in base.items() if k != "080"}
    no_pos = {k: v for k, v in base.items() if k != "131"}
    no_time = {k: v for k, v in base.items() if k != "071"}
    block = spec.create([spec.cv_record.create(r) for r in (v0, no_version, no_addr, no_pos, no_time)])
    data = block.unparse().to_bytes()
    raw, skipped = RawAdsb(), Counter()
    assert decode_block(cat021_spec(), data, 0, len(data), float("nan"), raw, skipped)
    assert raw.records == 5
    assert skipped == {"CAT021 record without I021/080": 1, "CAT021 record without a position (I021/130/131)": 1,
                       "CAT021 record without a time (I021/071/073/077)": 1}
    t = build_table(raw, "raw", DAY, skipped, {}, float("nan")).to_pylist()
    assert [(r["nucp"], r["nic"]) for r in t] == [(7, None), (7, None)]   # no 210, no NACp: a NUCp
    assert t[0]["aircraft_id"] == "ABCDEF" and t[0]["lat_deg"] == 45.0 and t[0]["lon_deg"] == -45.0
    assert t[0]["time"] == dt.datetime(2026, 1, 15, 1, tzinfo=dt.timezone.utc)
    assert t[0]["geometric_altitude_m"] is None and t[0]["pressure_altitude_ft"] is None


def test_real_sample_against_libasterix():
    """cat21_re.ast (2 records; no reference printout ships with it): every value we read
    equals libasterix's own decoding of the same bytes."""
    path = SAMPLES / "cat21_re.ast"
    if not path.exists():
        pytest.skip("shared ASTERIX samples not present")
    from asterix.base import Bits, RawDatablock
    spec = cat021("Cat_021_2_6")
    data = path.read_bytes()
    want = []
    for db in RawDatablock.parse(Bits.from_bytes(data)):
        for rec in spec.cv_uap.parse(db.get_raw_records()):
            pos = rec.get_item("130").variation
            want.append((format(rec.get_item("080").as_uint(), "06X"),
                         rec.get_item("073").variation.content.as_quantity("s"),
                         pos.get_item("LAT").variation.content.as_quantity("°"),
                         pos.get_item("LON").variation.content.as_quantity("°"),
                         rec.get_item("090").variation.get_item("NUCPNIC").as_uint(),
                         rec.get_item("010").variation.get_item("SIC").as_uint()))
    res = read_asterix(path, SITES, dt.date(2016, 5, 5))
    got = [(r["aircraft_id"], (r["time"] - dt.datetime(2016, 5, 5, tzinfo=dt.timezone.utc)).total_seconds(),
            r["lat_deg"], r["lon_deg"], r["nucp"], r["sic"]) for r in res.adsb.to_pylist()]
    assert len(got) == len(want) == 2
    for g, w in zip(got, want):
        assert g[0] == w[0] and g[4:] == w[4:]
        assert g[1] == pytest.approx(w[1], abs=1e-6)       # us rounding of 1/128 s
        assert g[2] == pytest.approx(w[2], abs=1e-12) and g[3] == pytest.approx(w[3], abs=1e-12)
    assert got[0][:2] == ("000001", pytest.approx(28802.921875, abs=1e-6))
    assert set(res.adsb.column("time_source").to_pylist()) == {"073"}
