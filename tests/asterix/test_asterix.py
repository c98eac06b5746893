"""ASTERIX CAT048 ingest: framing detection, decoding, damage, days, parallel."""

from __future__ import annotations

import datetime as dt
import re
import struct
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # asterix_fixtures

from asterix_fixtures import (  # noqa: E402
    cat048,
    encode_blocks,
    final_record,
    pcap_bytes,
    pcapng_bytes,
    simulate_plots,
    udp_frame,
    write_cat048,
)

from conftest import SHARED  # noqa: E402
from pipeline.asterix import (  # noqa: E402
    ASTERIX_SUFFIXES,
    OUTPUT_SCHEMA,
    AsterixError,
    AsterixResult,
    is_asterix_path,
    read_asterix,
    read_many,
)

SAMPLES = SHARED / "samples" / "asterix"
FIRST_DAY = dt.date(2024, 3, 9)  # simulate_plots starts 2024-03-09 23:50 UTC

RHO_LSB_M = 1852.0 / 256
THETA_LSB = 360.0 / 65536
TOD_LSB_S = 1.0 / 128
FL_LSB_M = 25 * 0.3048


@pytest.fixture(scope="module")
def sim():
    return simulate_plots(300, seed=11)


def _date_for(framing):
    return FIRST_DAY if framing in ("raw", "final") else None


def _sorted(table: pa.Table) -> pa.Table:
    return table.sort_by([("radar_id", "ascending"), ("time", "ascending"), ("range_m", "ascending")])


def _circular(a, b):
    return np.abs((a - b + 180.0) % 360.0 - 180.0)


def _assert_same_plots(decoded: pa.Table, plots: pa.Table):
    """Decoded rows equal the plots within the ASTERIX resolutions."""
    assert decoded.schema == OUTPUT_SCHEMA
    assert decoded.num_rows == plots.num_rows
    d = _sorted(decoded)
    p = _sorted(plots)
    assert d.column("radar_id").to_pylist() == p.column("radar_id").to_pylist()
    assert d.column("aircraft_id").to_pylist() == p.column("aircraft_id").to_pylist()
    assert d.column("associable").to_pylist() == [a is not None for a in p.column("aircraft_id").to_pylist()]
    t_d = d.column("time").cast(pa.int64()).to_numpy()
    t_p = p.column("time").cast(pa.timestamp("us", tz="UTC")).cast(pa.int64()).to_numpy()
    assert np.max(np.abs(t_d - t_p)) <= TOD_LSB_S / 2 * 1e6 + 1
    assert np.max(np.abs(d.column("range_m").to_numpy() - p.column("range_m").to_numpy())) <= RHO_LSB_M / 2 + 1e-6
    az = d.column("azimuth_deg").to_numpy()
    assert np.all((az >= 0) & (az < 360))
    assert np.max(_circular(az, p.column("azimuth_deg").to_numpy())) <= THETA_LSB / 2 + 1e-9
    # I048/090 is a pressure altitude: stored as pressure_altitude_ft, no altitude_m (a height)
    assert "altitude_m" not in d.column_names
    alt_d = d.column("pressure_altitude_ft").to_numpy(zero_copy_only=False)
    alt_p = p.column("altitude_m").to_numpy(zero_copy_only=False)
    assert np.array_equal(np.isnan(alt_d), np.isnan(alt_p))
    ok = ~np.isnan(alt_p)
    assert np.all(np.mod(alt_d[ok], 25.0) == 0.0)
    assert np.max(np.abs(alt_d[ok] * 0.3048 - alt_p[ok])) <= FL_LSB_M / 2 + 1e-6
    assert d.column("track_number").null_count == 0
    assert set(d.column("report_type").to_pylist()) <= {"modes roll-call", "ssr"}


# --------------------------------------------------------------------------
# (1) round trip through every framing


@pytest.mark.parametrize("framing", ["raw", "final", "pcap", "pcapng"])
def test_round_trip(tmp_path, sim, framing):
    plots, sites = sim
    path = write_cat048(tmp_path / f"sim.{framing}", plots, sites, framing, mode_3a=True)
    result = read_asterix(path, sites, _date_for(framing))
    assert isinstance(result, AsterixResult)
    assert result.framing == framing
    assert result.skipped == {}
    _assert_same_plots(result.table, plots)
    # the recording really crosses midnight, and azimuths sit on both sides of north
    days = set(pc.strftime(result.table.column("time"), format="%Y-%m-%d").to_pylist())
    assert days == {"2024-03-09", "2024-03-10"}
    az = result.table.column("azimuth_deg").to_numpy()
    assert az.min() < 0.01 and az.max() > 359.99
    m3a = result.table.column("mode_3a").to_pylist()
    assert all(re.fullmatch("[0-7]{4}", s) for s in m3a)


def test_detection_ignores_the_suffix(tmp_path, sim):
    plots, sites = sim
    for framing, name in [("final", "x.raw"), ("raw", "x.ff"), ("pcap", "x.ast"), ("pcapng", "x.pcap")]:
        path = write_cat048(tmp_path / name, plots.slice(0, 20), sites, framing)
        assert read_asterix(path, sites, FIRST_DAY).framing == framing


def test_optional_items_absent(tmp_path, sim):
    plots, sites = sim
    path = write_cat048(tmp_path / "no070.raw", plots.slice(0, 30), sites, "raw")
    t = read_asterix(path, sites, FIRST_DAY).table
    assert t.column("mode_3a").null_count == t.num_rows
    nulls = plots.slice(0, 30).column("aircraft_id").null_count
    assert t.column("aircraft_id").null_count == nulls
    assert pc.sum(pc.invert(t.column("associable"))).as_py() == nulls
    assert t.filter(pc.invert(t.column("associable"))).column("report_type").to_pylist() == ["ssr"] * nulls


def test_pcap_nanosecond_and_pcapng_resolution(tmp_path, sim):
    plots, sites = sim
    blocks = encode_blocks(plots.slice(0, 40), sites)
    frames = [(udp_frame(b, bytes([10, 0, 0, 1]), ident=i), t + 0.01) for i, (b, t) in enumerate(blocks)]
    (tmp_path / "ns.pcap").write_bytes(pcap_bytes(frames, nanoseconds=True))
    (tmp_path / "ns.pcapng").write_bytes(pcapng_bytes(frames, tsresol_exp10=9))
    for name in ("ns.pcap", "ns.pcapng"):
        _assert_same_plots(read_asterix(tmp_path / name, sites).table, plots.slice(0, 40))


def test_link_layers(tmp_path, sim):
    """VLAN-tagged Ethernet, IPv6, Linux cooked capture, raw IP links."""
    plots, sites = sim
    blocks = encode_blocks(plots.slice(0, 30), sites)
    src = bytes([10, 0, 0, 1])
    eth_frames = [(udp_frame(b, src, ident=i), t) for i, (b, t) in enumerate(blocks)]

    def vlan(frame):
        return frame[:12] + b"\x81\x00\x00\x05" + frame[12:]

    def ipv6(frame):
        udp = frame[14 + 20 :]
        here, group = b"\xfe\x80" + b"\x00" * 13 + b"\x01", b"\xff\x02" + b"\x00" * 13 + b"\x02"
        ip6 = struct.pack("!IHBB16s16s", 6 << 28, len(udp), 17, 64, here, group)
        return frame[:12] + b"\x86\xdd" + ip6 + udp

    def sll(frame):
        return struct.pack("!HHH8sH", 0, 1, 6, b"\x02" * 8, 0x0800) + frame[14:]

    captures = {
        "vlan.pcap": pcap_bytes([(vlan(f), t) for f, t in eth_frames]),
        "ipv6.pcap": pcap_bytes([(ipv6(f), t) for f, t in eth_frames]),
        "sll.pcap": pcap_bytes([(sll(f), t) for f, t in eth_frames], linktype=113),
        "rawip.pcap": pcap_bytes([(f[14:], t) for f, t in eth_frames], linktype=101),
    }
    for name, data in captures.items():
        (tmp_path / name).write_bytes(data)
        r = read_asterix(tmp_path / name, sites)
        assert r.skipped == {}, name
        _assert_same_plots(r.table, plots.slice(0, 30))


@pytest.mark.parametrize("edition", [f"Cat_048_1_{e}" for e in range(27, 33)])
def test_every_libasterix_edition_with_every_item(tmp_path, edition):
    """Records holding every CAT048 item of an edition (RE and SP included),
    built by libasterix, decode to what libasterix itself reads back."""
    from asterix.base import Bits, Compound, Element, Explicit, Extended, Group, RawDatablock, Repetitive
    from asterix.base import RuleVariationDependent

    spec = cat048(edition)

    def var_of(rule):
        return rule.cv_default_variation if issubclass(rule, RuleVariationDependent) else rule.cv_variation

    def arg_for(var, seed):
        if issubclass(var, (Element, Group)):
            return seed % (1 << var.cv_bit_size)
        if issubclass(var, Extended):
            return tuple(seed % (1 << sum(x[1] for x in grp if x is not None)) for grp in var.cv_items_list)
        if issubclass(var, Repetitive):
            return [arg_for(var.cv_variation, seed), arg_for(var.cv_variation, seed >> 5)]
        if issubclass(var, Explicit):
            return b"\x01\x02\x03"
        if issubclass(var, Compound):
            return {n.cv_name: arg_for(var_of(n.cv_rule), seed) for n in var.cv_items_list if n is not None}
        raise TypeError(var)

    rng = np.random.default_rng(3)
    records = []
    for _ in range(5):
        seed = int(rng.integers(1, 1 << 62)) | (1 << 70) | 0x5A5A
        args = {}
        for name, nsp in spec.cv_record.cv_items_dict.items():
            args[name] = b"\x11\x22\x33" if name in ("RE", "SP") else arg_for(var_of(nsp.cv_rule), seed)
        args["010"] = (("SAC", 1), ("SIC", 2))
        records.append(spec.cv_record.create(args))
    data = spec.create(records).unparse().to_bytes()
    (tmp_path / "all.raw").write_bytes(data)
    sites = pa.table({"radar_id": ["X"], "sac": [1], "sic": [2]})
    result = read_asterix(tmp_path / "all.raw", sites, FIRST_DAY)
    valid_tod = []
    (block,) = RawDatablock.parse(Bits.from_bytes(data))
    for rec in spec.cv_uap.parse(block.get_raw_records()):

        def v(item, sub=None):
            var = rec.get_item(item).variation
            return (var if sub is None else var.get_item(sub).variation).as_uint()

        valid_tod.append(v("140") < 86400 * 128)
        want = {
            "rho": v("040", "RHO"),
            "theta": v("040", "THETA"),
            "fl": (v("090", "FL") ^ 0x2000) - 0x2000,
            "m3a": format(v("070", "MODE3A"), "04o"),
            "tn": v("161", "TRN"),
            "addr": format(v("220"), "06X"),
            "tod": v("140"),
        }
        if not valid_tod[-1]:
            continue
        row = result.table.slice(sum(valid_tod) - 1, 1).to_pylist()[0]
        assert round(row["range_m"] / RHO_LSB_M) == want["rho"]
        assert round(row["azimuth_deg"] / THETA_LSB) == want["theta"]
        assert row["pressure_altitude_ft"] == want["fl"] * 25.0
        assert row["mode_3a"] == want["m3a"]
        assert row["track_number"] == want["tn"]
        assert row["aircraft_id"] == want["addr"]
        t = row["time"]
        tod = (t - dt.datetime(t.year, t.month, t.day, tzinfo=t.tzinfo)).total_seconds()
        assert round(tod * 128) == want["tod"]
    assert result.table.num_rows == sum(valid_tod)
    assert result.skipped.get("time of day out of range", 0) == len(valid_tod) - sum(valid_tod)


# --------------------------------------------------------------------------
# (2) the real sample against the reference decoder's printout


def _reference_records(txt: str) -> tuple[list[dict], dict[int, int]]:
    """CAT048 records (the items the test compares) and block categories."""
    keys = {
        "System Area Code": ("sac", int),
        "System Identification Code": ("sic", int),
        "Time Of Day": ("tod", int),
        "RHO": ("rho", int),
        "THETA": ("theta", int),
        "FlightLevel": ("fl", int),
        "AircraftAddress": ("addr", str),
        "Track Number": ("tn", int),
        "Mode-3/A reply code": ("m3a", str),
        "TYP": ("typ", int),
    }
    records: list[dict] = []
    blocks: dict[int, int] = {}
    cat = None
    current = None
    for line in txt.splitlines():
        line = line.strip()
        if line.startswith("Category:"):
            cat = int(line.split(":")[1])
            blocks[cat] = blocks.get(cat, 0) + 1
            current = None
        elif line.startswith("Data Record"):
            current = {}
            if cat == 48:
                records.append(current)
        elif cat == 48 and current is not None and ":" in line:
            name, _, value = line.partition(":")
            if name in keys:
                key, conv = keys[name]
                current[key] = conv(value.split()[0])
    return records, blocks


def test_real_sample_matches_reference_decoder():
    pcap = SAMPLES / "cat_034_048.pcap"
    txt = SAMPLES / "cat_034_048.txt"
    if not pcap.exists() or not txt.exists():
        pytest.skip("shared ASTERIX samples not present")
    reference, blocks = _reference_records(txt.read_text())
    assert len(reference) == 128 and blocks == {48: 86, 34: 34}
    sources = sorted({(r["sac"], r["sic"]) for r in reference})
    sites = pa.table(
        {
            "radar_id": [f"S{sac}-{sic}" for sac, sic in sources],
            "sac": [s[0] for s in sources],
            "sic": [s[1] for s in sources],
        }
    )
    result = read_asterix(pcap, sites)
    assert result.framing == "pcap"
    with_position = [r for r in reference if "rho" in r]
    assert result.skipped == {
        "unknown category 34": 34,
        "record without I048/040": len(reference) - len(with_position),
    }
    rows = result.table.to_pylist()
    assert len(rows) == len(with_position) == 126
    midnight = dt.datetime(2016, 5, 5, tzinfo=dt.timezone.utc)  # the packets' UTC date
    typ_text = ["no detection", "psr", "ssr", "ssr+psr", "modes all-call", "modes roll-call",
                "modes all-call+psr", "modes roll-call+psr"]  # fmt: skip
    for row, ref in zip(rows, with_position):
        assert row["radar_id"] == f"S{ref['sac']}-{ref['sic']}"
        assert round((row["time"] - midnight).total_seconds() * 128) == ref["tod"]
        assert round(row["range_m"] / 1852 * 256) == ref["rho"]
        assert round(row["azimuth_deg"] / 360 * 65536) == ref["theta"]
        if "fl" in ref:
            assert row["pressure_altitude_ft"] == ref["fl"] * 25.0
        else:
            assert row["pressure_altitude_ft"] is None
        assert row["aircraft_id"] == ref.get("addr")
        assert row["associable"] == ("addr" in ref)
        assert row["track_number"] == ref.get("tn")
        assert row["mode_3a"] == ref.get("m3a")
        assert row["report_type"] == typ_text[ref["typ"]]


def test_other_real_samples():
    if not SAMPLES.exists():
        pytest.skip("shared ASTERIX samples not present")
    sites = pa.table({"radar_id": ["A"], "sac": [25], "sic": [201]})
    raw = read_asterix(SAMPLES / "cat048.raw", sites, dt.date(2016, 5, 5))
    assert raw.framing == "raw" and raw.skipped == {}
    row = raw.table.to_pylist()[0]
    assert (row["aircraft_id"], row["mode_3a"], row["track_number"]) == ("3C660C", "1000", 3563)
    assert round(row["range_m"] / 1852 * 256) == 50607 and row["pressure_altitude_ft"] == 1320 * 25.0
    ast = read_asterix(SAMPLES / "cat21_re.ast", sites, dt.date(2016, 5, 5))
    assert (ast.framing, ast.table.num_rows, ast.skipped, ast.adsb.num_rows) == ("raw", 0, {}, 2)
    # CAT001/002 in ORADIS-wrapped datagrams: 5 CAT001 and 1 CAT002 blocks, as printed
    _, blocks = _reference_records((SAMPLES / "cat_001_002.txt").read_text())
    cap = read_asterix(SAMPLES / "cat_001_002.pcap", sites)
    assert cap.table.num_rows == 0
    assert cap.skipped == {f"unknown category {c}": k for c, k in blocks.items()}


# --------------------------------------------------------------------------
# (3) damage


@pytest.fixture(scope="module")
def blocks(sim):
    plots, sites = sim
    return encode_blocks(plots.slice(0, 60), sites, max_records=4, block_seconds=60.0)


def _records_in(block: bytes) -> int:
    from pipeline.asterix.spec import cat048_decoder as _cat048_decoder

    return len(_cat048_decoder().decode(block))


def _read_raw(tmp_path, data: bytes, sites, name="x.raw") -> AsterixResult:
    (tmp_path / name).write_bytes(data)
    return read_asterix(tmp_path / name, sites, FIRST_DAY)


def test_truncated_last_block(tmp_path, sim, blocks):
    _, sites = sim
    data = b"".join(b for b, _ in blocks)
    cut = data[: len(data) - len(blocks[-1][0]) // 2]
    r = _read_raw(tmp_path, cut, sites)
    assert r.skipped == {"truncated block": 1}
    assert r.table.num_rows == 60 - _records_in(blocks[-1][0])


@pytest.mark.parametrize("delta", [+7, -5, "tiny"])
def test_corrupt_length(tmp_path, sim, blocks, delta):
    _, sites = sim
    raw = [bytearray(b) for b, _ in blocks]
    k = 5
    ln = len(raw[k])
    new = 1 if delta == "tiny" else ln + delta
    raw[k][1:3] = struct.pack(">H", new)
    r = _read_raw(tmp_path, b"".join(raw), sites)
    assert r.table.num_rows == 60 - _records_in(blocks[k][0])
    assert set(r.skipped) <= {"bad length", "garbage bytes"} and r.skipped.get("bad length") == 1


def test_garbage_between_and_before_blocks(tmp_path, sim, blocks):
    _, sites = sim
    garbage = b"\x00\xffthis is not asterix\x00" * 3
    parts = [b for b, _ in blocks]
    data = garbage + b"".join(parts[:7]) + garbage + b"".join(parts[7:])
    r = _read_raw(tmp_path, data, sites)
    assert r.framing == "raw"
    assert r.table.num_rows == 60
    assert r.skipped == {"garbage bytes": 2 * len(garbage)}


def test_unknown_categories_and_cat034_are_counted(tmp_path, sim, blocks):
    import asterix.generated as gen

    _, sites = sim
    cat034 = gen.Cat_034_1_29
    north = cat034.create([cat034.cv_record.create({"000": 1, "010": (("SAC", 25), ("SIC", 201))})])
    north = north.unparse().to_bytes()
    odd = bytes([250, 0, 8, 0x80, 1, 2, 3, 4])  # a category nobody publishes
    parts = [b for b, _ in blocks]
    data = north + b"".join(parts[:3]) + odd + b"".join(parts[3:9]) + north + b"".join(parts[9:])
    r = _read_raw(tmp_path, data, sites)
    assert r.table.num_rows == 60
    assert r.skipped == {"unknown category 34": 2, "unknown category 250": 1}


def test_undecodable_record(tmp_path, sim, blocks):
    _, sites = sim
    parts = [b for b, _ in blocks]
    # FSPEC announces I048/010, I048/140, I048/020, I048/040 but the block ends
    broken = bytes([48, 0, 7, 0xF0, 1, 2, 3])
    r = _read_raw(tmp_path, b"".join(parts[:4]) + broken + b"".join(parts[4:]), sites)
    assert r.table.num_rows == 60
    assert r.skipped == {"undecodable CAT048 block": 1}


def test_damaged_final_records(tmp_path, sim, blocks):
    _, sites = sim
    recs = [bytearray(final_record(b, (t % 86400) + 0.05)) for b, t in blocks]
    recs[3][-1] = 0x00  # broken trailer
    data = b"".join(recs[:8]) + b"\x13\x37junk" + b"".join(recs[8:])
    data = data[:-6]  # the last record is cut
    r = _read_raw(tmp_path, data, sites, "x.ff")
    assert r.framing == "final"
    assert set(r.skipped) == {"bad final record", "truncated final record"}
    assert r.skipped["truncated final record"] == 1
    assert r.table.num_rows == 60 - _records_in(blocks[3][0]) - _records_in(blocks[-1][0])


def test_damaged_pcap(tmp_path, sim, blocks):
    _, sites = sim
    frames = [(udp_frame(b, bytes([10, 0, 0, 1]), ident=i), t + 0.02) for i, (b, t) in enumerate(blocks)]
    t0 = frames[0][1]
    dns = udp_frame(b"\x12\x34\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x03www", bytes([10, 0, 0, 9]))
    arp = b"\xff" * 6 + b"\x02" * 6 + b"\x08\x06" + b"\x00" * 28
    blk = blocks[2][0]
    cut = udp_frame(blk[: len(blk) - 3], bytes([10, 0, 0, 1]))  # datagram shorter than its block
    two = udp_frame(blocks[4][0] + b"\x00\x00trailing", bytes([10, 0, 0, 1]))
    frames = frames[:2] + [(dns, t0), (arp, t0), (cut, t0)] + [(two, t0)] + frames[5:]
    data = pcap_bytes(frames)
    data = data[:-10]  # the capture stops mid-packet
    (tmp_path / "d.pcap").write_bytes(data)
    r = read_asterix(tmp_path / "d.pcap", sites)
    assert r.framing == "pcap"
    lost = {2, 3, len(blocks) - 1}  # block 3 was replaced by the ARP packet; the last is cut
    assert r.skipped["non-ASTERIX UDP payload"] == 1
    assert r.skipped["non-IP packet"] == 1
    assert r.skipped["truncated block"] >= 1
    assert r.skipped["garbage bytes"] == len(b"\x00\x00trailing")
    assert "truncated pcap record" in r.skipped
    assert r.table.num_rows == 60 - sum(_records_in(blocks[i][0]) for i in lost)


def test_ip_fragments_are_reassembled(tmp_path, sim, blocks):
    _, sites = sim
    payload = b"".join(b for b, _ in blocks[:10])
    frame = udp_frame(payload, bytes([10, 0, 0, 1]), ident=77)
    eth, ip = frame[:14], frame[14:]
    body = ip[20:]
    pieces = []
    step = 128
    for off in range(0, len(body), step):
        chunk = body[off : off + step]
        more = off + step < len(body)
        hdr = bytearray(ip[:20])
        hdr[2:4] = struct.pack(">H", 20 + len(chunk))
        hdr[6:8] = struct.pack(">H", (0x2000 if more else 0) | (off // 8))
        pieces.append((eth + bytes(hdr) + chunk, blocks[9][1]))
    pieces = [pieces[-1]] + pieces[:-1]  # out of order
    (tmp_path / "frag.pcap").write_bytes(pcap_bytes(pieces))
    r = read_asterix(tmp_path / "frag.pcap", sites)
    assert r.skipped == {}
    assert r.table.num_rows == sum(_records_in(b) for b, _ in blocks[:10])


# --------------------------------------------------------------------------
# (4) not ASTERIX at all, and other refusals


@pytest.mark.parametrize(
    "content",
    [
        b"radar_id,time,range_m\nR1,2024-01-01T00:00:00,1000\n" * 50,
        np.random.default_rng(1).bytes(20000),
        b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 10,
        b"",
    ],
    ids=["csv", "random", "png", "empty"],
)
def test_not_asterix_raises(tmp_path, sim, content):
    _, sites = sim
    path = tmp_path / "plots.ast"
    path.write_bytes(content)
    with pytest.raises(AsterixError, match="plots.ast"):
        read_asterix(path, sites, FIRST_DAY)


def test_pcap_without_asterix_raises(tmp_path, sim):
    _, sites = sim
    dns = udp_frame(b"\x12\x34\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x03www", bytes([10, 0, 0, 9]))
    (tmp_path / "dns.pcap").write_bytes(pcap_bytes([(dns, 1.7e9)] * 3))
    with pytest.raises(AsterixError, match="dns.pcap.*no ASTERIX"):
        read_asterix(tmp_path / "dns.pcap", sites)


@pytest.mark.parametrize("framing", ["raw", "final"])
def test_raw_and_final_need_a_date(tmp_path, sim, framing):
    plots, sites = sim
    path = write_cat048(tmp_path / f"x.{framing}", plots.slice(0, 10), sites, framing)
    with pytest.raises(AsterixError, match=rf"x\.{framing}.*--date"):
        read_asterix(path, sites)


def test_sites_mapping(tmp_path, sim):
    plots, sites = sim
    path = write_cat048(tmp_path / "x.pcap", plots, sites, "pcap")
    with pytest.raises(AsterixError, match="sac/sic"):
        read_asterix(path, sites.drop(["sac", "sic"]))
    # R2 and R4 lose their data source ids: their records are counted, not kept
    partial = sites.set_column(4, "sac", pa.array([25, None, 7, None], pa.int64()))
    r = read_asterix(path, partial)
    radars = plots.column("radar_id").to_pylist()
    assert sorted(set(r.table.column("radar_id").to_pylist())) == ["R1", "R3"]
    assert r.skipped == {
        "no sac/sic in sites: 25/202": radars.count("R2"),
        "no sac/sic in sites: 0/255": radars.count("R4"),
    }
    # sac/sic given as floats and strings (as CSV readers may produce) map too
    loose = pa.table(
        {"radar_id": ["R1", "R2", "R3", "R4"], "sac": ["25", "25.0", "7", "0"], "sic": [201.0, 202.0, 13.0, 255.0]}
    )
    assert read_asterix(path, loose).table.num_rows == plots.num_rows
    clash = pa.table({"radar_id": ["A", "B"], "sac": [1, 1], "sic": [2, 2]})
    with pytest.raises(AsterixError, match="1/2"):
        read_asterix(path, clash)


def test_suffixes():
    assert ASTERIX_SUFFIXES == {".ast", ".pcap", ".pcapng", ".ff", ".raw", ".asterix"}
    assert is_asterix_path("a/b/REC.PCAP") and is_asterix_path(Path("x.ff"))
    assert not is_asterix_path("plots.parquet") and not is_asterix_path("plots.csv")


# --------------------------------------------------------------------------
# (5) days and midnight


def _one_radar_plots(times: list[str]) -> tuple[pa.Table, pa.Table]:
    n = len(times)
    plots = pa.table(
        {
            "radar_id": ["R1"] * n,
            "aircraft_id": ["ABCDEF"] * n,
            "time": pa.array(np.array(times, dtype="datetime64[us]"), pa.timestamp("us", tz="UTC")),
            "range_m": [10000.0 + i for i in range(n)],
            "azimuth_deg": [float(i) for i in range(n)],
            "altitude_m": [3000.0] * n,
        }
    )
    sites = pa.table({"radar_id": ["R1"], "sac": [9], "sic": [9]})
    return plots, sites


MIDNIGHT_TIMES = [
    "2024-12-31T23:59:58.000",
    "2024-12-31T23:59:59.500",
    "2024-12-31T23:59:59.990",
    "2025-01-01T00:00:00.000",
    "2025-01-01T00:00:00.400",
    "2025-01-01T00:00:03.000",
    "2025-01-01T00:30:00.000",
]


@pytest.mark.parametrize("framing", ["raw", "final", "pcap", "pcapng"])
def test_midnight_roll_over(tmp_path, framing):
    plots, sites = _one_radar_plots(MIDNIGHT_TIMES)
    # one record per block; packets stamped 50 ms after the plot, so the
    # 23:59:59.990 plot travels in a packet stamped after midnight
    path = write_cat048(tmp_path / f"m.{framing}", plots, sites, framing, max_records=1)
    date = dt.date(2024, 12, 31) if framing in ("raw", "final") else None
    _assert_same_plots(read_asterix(path, sites, date).table, plots)


def test_pcap_date_argument_is_the_first_packets_date(tmp_path):
    plots, sites = _one_radar_plots(MIDNIGHT_TIMES)
    path = write_cat048(tmp_path / "m.pcap", plots, sites, "pcap", max_records=1)
    shifted = read_asterix(path, sites, dt.date(2030, 6, 1)).table
    got = shifted.column("time").cast(pa.int64()).to_numpy()
    want = plots.column("time").cast(pa.int64()).to_numpy()
    days = (dt.date(2030, 6, 1) - dt.date(2024, 12, 31)).days
    assert np.max(np.abs(got - want - days * 86_400_000_000)) <= 4000


def test_raw_recording_starting_after_midnight_and_long(tmp_path):
    # a raw recording over two midnights, dated by its first record
    times = ["2025-01-01T22:00:00", "2025-01-02T03:00:00", "2025-01-02T13:00:00", "2025-01-02T23:59:59",
             "2025-01-03T00:00:01", "2025-01-03T10:00:00"]  # fmt: skip
    plots, sites = _one_radar_plots(times)
    path = write_cat048(tmp_path / "long.raw", plots, sites, "raw", max_records=1)
    _assert_same_plots(read_asterix(path, sites, dt.date(2025, 1, 1)).table, plots)


def test_pcap_stamps_that_disagree_are_not_trusted(tmp_path):
    plots, sites = _one_radar_plots(MIDNIGHT_TIMES)
    blocks = encode_blocks(plots, sites, max_records=1)
    # the capture clock runs 5 hours fast: day from the first packet, then unwrap
    frames = [(udp_frame(b, bytes([10, 0, 9, 9])), t + 5 * 3600) for b, t in blocks]
    (tmp_path / "fast.pcap").write_bytes(pcap_bytes(frames))
    r = read_asterix(tmp_path / "fast.pcap", sites, dt.date(2024, 12, 31))
    _assert_same_plots(r.table, plots)
    assert "packet time stamps ignored (disagree with I048/140)" in r.stats


def test_final_header_times_used_for_days(tmp_path):
    # records out of time order around midnight: final header times settle it
    plots, sites = _one_radar_plots(MIDNIGHT_TIMES)
    blocks = encode_blocks(plots, sites, max_records=1)
    order = [0, 1, 3, 2, 4, 5, 6]  # the 23:59:59.990 plot recorded after a 00:00 one
    data = b"".join(final_record(blocks[i][0], (blocks[i][1] + 0.05) % 86400) for i in order)
    (tmp_path / "o.ff").write_bytes(data)
    _assert_same_plots(read_asterix(tmp_path / "o.ff", sites, dt.date(2024, 12, 31)).table, plots)


# --------------------------------------------------------------------------
# (6) several files in parallel


def test_read_many_parallel_equals_sequential(tmp_path, sim):
    plots, sites = sim
    paths = []
    for i, framing in enumerate(["pcap", "pcapng", "pcap"]):
        part = plots.slice(i * 100, 100)
        paths.append(write_cat048(tmp_path / f"f{i}.{framing}", part, sites, framing))
    sequential = read_many(paths, sites, max_workers=1)
    parallel = read_many(paths, sites, max_workers=2)
    assert [r.framing for r in parallel] == ["pcap", "pcapng", "pcap"]
    for a, b, p in zip(sequential, parallel, paths):
        assert a.table.equals(b.table)
        assert a.skipped == b.skipped
        assert a.table.equals(read_asterix(p, sites).table)
    bad = tmp_path / "bad.ast"
    bad.write_bytes(b"hello, world\n" * 100)
    mixed = read_many([paths[0], bad], sites, FIRST_DAY, max_workers=2, return_exceptions=True)
    assert mixed[0].table.equals(sequential[0].table)
    assert isinstance(mixed[1], AsterixError) and "bad.ast" in str(mixed[1])
    with pytest.raises(AsterixError, match="bad.ast"):
        read_many([bad, paths[0]], sites, FIRST_DAY, max_workers=2)
    assert read_many([], sites) == []
