"""Test fixtures: ASTERIX CAT048 recordings encoded with libasterix.

``write_cat048(path, plots, sites, framing)`` turns simulated plots (contract
columns radar_id, aircraft_id, time, range_m, azimuth_deg, altitude_m) into a
recording.  Every record carries I048/010, 140, 020, 040, 090 (when the
altitude is not null), 161, 220 (when aircraft_id is not null) and, when the
plots have a ``mode_3a`` column (or ``mode_3a=True``), 070.  The items are
built and encoded by libasterix (or, with ``encoder="numpy"``, by a
vectorised encoder here that writes the same bytes, for scenarios too big
for libasterix's speed); the framing around the data blocks (pcap, pcapng,
final) is written here.  A block's packet (or final record) time
stamp is its last plot's time plus ``latency_s`` (default 0.05 s).

Quantisation, so that tests know what to expect back:

* time of day: round(seconds of the UTC day x 128), modulo one day;
* RHO: round(range_m / 1852 x 256), at most 65535;
* THETA: round(azimuth_deg / 360 x 65536) modulo 65536;
* flight level: round(altitude_m / 0.3048 / 25) quarter flight levels;
* Mode S address: aircraft_id read as hex when it is six hex digits, else
  crc32(aircraft_id) & 0xFFFFFF;
* track number: the plots' ``track_number`` column, else
  1 + crc32(radar_id/aircraft_id) % 4095.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pyarrow as pa

DEFAULT_EDITION = "Cat_048_1_32"

_CAT048 = {}


def cat048(edition: str = DEFAULT_EDITION):
    """The libasterix class of a CAT048 edition, e.g. ``"Cat_048_1_27"``."""
    if edition not in _CAT048:
        import asterix.generated as gen

        _CAT048[edition] = getattr(gen, edition)
    return _CAT048[edition]


def address_of(aircraft_id) -> int | None:
    if aircraft_id is None:
        return None
    s = str(aircraft_id)
    if len(s) == 6:
        try:
            return int(s, 16)
        except ValueError:
            pass
    return zlib.crc32(s.encode()) & 0xFFFFFF


def track_of(radar_id, aircraft_id) -> int:
    return 1 + zlib.crc32(f"{radar_id}/{aircraft_id}".encode()) % 4095


def squawk_of(aircraft_id) -> str:
    return format(zlib.crc32(f"sq{aircraft_id}".encode()) % 4096, "04o")


def encode_record(
    spec,
    sac: int,
    sic: int,
    tod128: int,
    rho256: int,
    theta16: int,
    fl4: int | None,
    track: int | None,
    address: int | None,
    mode_3a: str | None = None,
    typ: int | None = None,
):
    """One libasterix CAT048 record from raw item values."""
    items = {
        "010": (("SAC", sac), ("SIC", sic)),
        "140": tod128,
        "020": ((("TYP", typ if typ is not None else (5 if address is not None else 2)), 0, 0, 0, 0, None),),
        "040": (("RHO", rho256), ("THETA", theta16)),
    }
    if mode_3a is not None:
        items["070"] = (0, 0, 0, 0, ("MODE3A", int(mode_3a, 8)))
    if fl4 is not None:
        items["090"] = (0, 0, ("FL", fl4))
    if track is not None:
        items["161"] = (0, ("TRN", track))
    if address is not None:
        items["220"] = address
    return spec.cv_record.create(items)


def quantise(plots: pa.Table) -> dict[str, np.ndarray]:
    """The raw ASTERIX values write_cat048 encodes for each plot."""
    t_us = plots.column("time").cast(pa.timestamp("us", tz="UTC")).cast(pa.int64()).to_numpy()
    day_us = 86_400_000_000
    day = t_us // day_us
    tod128 = np.rint((t_us - day * day_us) * 128 / 1e6).astype(np.int64)
    day = day + tod128 // (86400 * 128)
    tod128 = tod128 % (86400 * 128)
    rho = np.minimum(np.rint(plots.column("range_m").to_numpy() / 1852.0 * 256).astype(np.int64), 65535)
    theta = np.rint(plots.column("azimuth_deg").to_numpy() / 360.0 * 65536).astype(np.int64) % 65536
    alt = plots.column("altitude_m").to_numpy(zero_copy_only=False)
    alt = np.asarray(alt, dtype=float)
    fl4 = np.where(np.isfinite(alt), np.rint(np.nan_to_num(alt) / 0.3048 / 25), np.nan)
    return {"t_us": t_us, "day": day, "tod128": tod128, "rho": rho, "theta": theta, "fl4": fl4}


def _encoder_inputs(plots: pa.Table, sites: pa.Table, mode_3a, block_seconds: float):
    """What both encoders start from: quantised values, per-plot ids, the
    SAC/SIC of each radar, and the plots' order into blocks (by block window,
    radar, time)."""
    q = quantise(plots)
    radar = [str(r) for r in plots.column("radar_id").to_pylist()]
    aircraft = plots.column("aircraft_id").to_pylist()
    names = set(plots.column_names)
    squawks = plots.column("mode_3a").to_pylist() if "mode_3a" in names else None
    tracks = plots.column("track_number").to_pylist() if "track_number" in names else None
    if mode_3a is None:
        mode_3a = squawks is not None
    src = {}
    for rid, sac, sic in zip(
        sites.column("radar_id").to_pylist(), sites.column("sac").to_pylist(), sites.column("sic").to_pylist()
    ):
        if sac is not None and sic is not None:
            src[str(rid)] = (int(sac), int(sic))

    t_s = q["t_us"] / 1e6
    window = np.floor(t_s / block_seconds).astype(np.int64)
    radar_rank = {r: i for i, r in enumerate(sorted(set(radar)))}
    rank = np.array([radar_rank[r] for r in radar], dtype=np.int64)
    order = np.lexsort((q["t_us"], rank, window))
    return q, radar, aircraft, squawks, tracks, mode_3a, src, t_s, window, rank, order


def encode_blocks(
    plots: pa.Table,
    sites: pa.Table,
    *,
    max_records: int = 24,
    block_seconds: float = 1.0,
    mode_3a: bool | None = None,
    edition: str = DEFAULT_EDITION,
    encoder: str = "libasterix",
) -> list[tuple[bytes, float]]:
    """Data blocks (bytes, packet time in seconds since 1970) for the plots.

    Plots are sorted by time, gathered per radar in ``block_seconds``
    windows, and packed up to ``max_records`` per block; a block's packet
    time is its last plot's time.

    ``encoder="numpy"`` writes the same bytes without libasterix, vectorised
    (libasterix builds about 4,000 records/s, too slow for the hundreds of
    thousands of plots of a simulated hour); see :func:`_encode_blocks_numpy`.
    """
    if encoder == "numpy":
        if edition != DEFAULT_EDITION:
            raise ValueError("the numpy encoder writes one layout; choose an edition with libasterix")
        return _encode_blocks_numpy(plots, sites, max_records=max_records, block_seconds=block_seconds,
                                    mode_3a=mode_3a)
    if encoder != "libasterix":
        raise ValueError(encoder)
    spec = cat048(edition)
    q, radar, aircraft, squawks, tracks, mode_3a, src, t_s, window, rank, order = _encoder_inputs(
        plots, sites, mode_3a, block_seconds)

    blocks: list[tuple[bytes, float]] = []
    pending: list = []
    key = None
    last_t = 0.0

    def flush():
        if pending:
            blocks.append((spec.create(pending).unparse().to_bytes(), last_t))
            pending.clear()

    for i in order:
        i = int(i)
        k = (int(window[i]), radar[i])
        if k != key or len(pending) >= max_records:
            flush()
            key = k
        sac, sic = src[radar[i]]
        ac = aircraft[i]
        fl4 = q["fl4"][i]
        sq = None
        if mode_3a:
            sq = squawks[i] if squawks is not None else squawk_of(ac)
        pending.append(
            encode_record(
                spec,
                sac,
                sic,
                int(q["tod128"][i]),
                int(q["rho"][i]),
                int(q["theta"][i]),
                None if not np.isfinite(fl4) else int(fl4),
                int(tracks[i]) if tracks is not None and tracks[i] is not None else track_of(radar[i], ac),
                address_of(ac),
                sq,
            )
        )
        last_t = float(t_s[i])
    flush()
    return blocks


def _encode_blocks_numpy(
    plots: pa.Table, sites: pa.Table, *, max_records: int, block_seconds: float, mode_3a: bool | None
) -> list[tuple[bytes, float]]:
    """:func:`encode_blocks` (same blocks, same bytes) built with numpy.

    The records carry the items :func:`encode_record` writes, whose layout is
    the same in CAT048 editions 1.21 to 1.32, in UAP order: FSPEC (2 octets:
    FRN 1-4 and 11 always, 5 = I048/070, 6 = I048/090, 8 = I048/220), I048/010
    SAC SIC, I048/140 (3 octets), I048/020 (one octet: TYP << 5, TYP 5 with a
    Mode S address else 2), I048/040 RHO THETA, I048/070 (12-bit code),
    I048/090 (14-bit two's complement quarter FL; V, G 0), I048/220
    (3 octets), I048/161 (12-bit track number).  The tests check it against
    libasterix byte for byte.
    """
    q, radar, aircraft, squawks, tracks, mode_3a, src, t_s, window, rank, order = _encoder_inputs(
        plots, sites, mode_3a, block_seconds)
    n = plots.num_rows

    # per-plot item values, in plot order (-1: item absent)
    addr_of = {ac: address_of(ac) for ac in set(aircraft)}
    addr = np.array([-1 if addr_of[ac] is None else addr_of[ac] for ac in aircraft], dtype=np.int64)
    if tracks is not None:
        trn = [int(t) if t is not None else track_of(r, ac) for t, r, ac in zip(tracks, radar, aircraft)]
    else:
        trn = [track_of(r, ac) for r, ac in zip(radar, aircraft)]
    trn = np.array(trn, dtype=np.int64)
    if mode_3a:
        sq = squawks if squawks is not None else [squawk_of(ac) for ac in aircraft]
        m3a = np.array([-1 if s is None else int(s, 8) for s in sq], dtype=np.int64)
    else:
        m3a = np.full(n, -1, dtype=np.int64)
    sac = np.array([src[r][0] for r in radar], dtype=np.int64)
    sic = np.array([src[r][1] for r in radar], dtype=np.int64)
    has_fl = np.isfinite(q["fl4"])
    fl = np.where(has_fl, np.nan_to_num(q["fl4"]), 0).astype(np.int64) & 0x3FFF
    has_addr, has_m3a = addr >= 0, m3a >= 0
    tod, rho, theta = q["tod128"], q["rho"], q["theta"]

    octets = [
        0xF1 | np.where(has_m3a, 0x08, 0) | np.where(has_fl, 0x04, 0),  # FSPEC: FX, as FRN 11 follows
        0x10 | np.where(has_addr, 0x80, 0),
        sac, sic,
        tod >> 16, tod >> 8, tod,
        np.where(has_addr, 5, 2) << 5,
        rho >> 8, rho, theta >> 8, theta,
        (m3a >> 8) & 0x0F, m3a,
        fl >> 8, fl,
        addr >> 16, addr >> 8, addr,
        (trn >> 8) & 0x0F, trn,
    ]  # fmt: skip
    present = [True] * 12 + [has_m3a] * 2 + [has_fl] * 2 + [has_addr] * 3 + [True] * 2
    table = (np.stack([np.broadcast_to(o, n) for o in octets], axis=1) & 0xFF).astype(np.uint8)[order]
    mask = np.stack([np.broadcast_to(m, n) for m in present], axis=1)[order]
    stream = table[mask].tobytes()  # the records, back to back, in block order
    offsets = np.concatenate([[0], np.cumsum(mask.sum(axis=1))])

    # a block starts where the (window, radar) key changes or max_records fill
    w, k = window[order], rank[order]
    new_key = np.ones(n, dtype=bool)
    new_key[1:] = (w[1:] != w[:-1]) | (k[1:] != k[:-1])
    run_start = np.maximum.accumulate(np.where(new_key, np.arange(n), 0))
    starts = np.flatnonzero(new_key | ((np.arange(n) - run_start) % max_records == 0))
    ends = np.append(starts[1:], n)
    t_last = t_s[order]
    blocks = []
    for s0, e0 in zip(starts.tolist(), ends.tolist()):
        body = stream[offsets[s0] : offsets[e0]]
        ln = 3 + len(body)
        blocks.append((bytes([48, ln >> 8, ln & 0xFF]) + body, float(t_last[e0 - 1])))
    return blocks


# --------------------------------------------------------------------------
# framings


def final_record(payload: bytes, tod_s: float, board: int = 0, line: int = 0, day: int = 0) -> bytes:
    ln = 8 + len(payload) + 4
    t = int(round(tod_s * 100)) % (1 << 24)
    return bytes([ln >> 8, ln & 0xFF, board, line, day, t >> 16, (t >> 8) & 0xFF, t & 0xFF]) + payload + b"\xa5" * 4


def _ip_checksum(header: bytes) -> int:
    s = sum(struct.unpack(f"!{len(header) // 2}H", header))
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    return ~s & 0xFFFF


def udp_frame(
    payload: bytes, src_ip: bytes, dst_ip: bytes = bytes([239, 1, 1, 1]), port: int = 8600, ident: int = 0
) -> bytes:
    """An Ethernet/IPv4/UDP frame carrying ``payload``."""
    udp = struct.pack("!HHHH", 40000, port, 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), ident & 0xFFFF, 0x4000, 31, 17, 0, src_ip, dst_ip)
    ip = ip[:10] + struct.pack("!H", _ip_checksum(ip)) + ip[12:]
    eth = b"\x01\x00\x5e" + dst_ip[1:] + b"\x02\x00\x00" + src_ip[1:] + b"\x08\x00"
    return eth + ip + udp


def pcap_bytes(frames: list[tuple[bytes, float]], nanoseconds: bool = False, linktype: int = 1) -> bytes:
    """A classic little-endian pcap file of (frame, time) pairs."""
    magic = 0xA1B23C4D if nanoseconds else 0xA1B2C3D4
    out = [struct.pack("<IHHiIII", magic, 2, 4, 0, 0, 65535, linktype)]
    scale = 1_000_000_000 if nanoseconds else 1_000_000
    for frame, t in frames:
        ticks = int(round(t * scale))
        out.append(struct.pack("<IIII", ticks // scale, ticks % scale, len(frame), len(frame)))
        out.append(frame)
    return b"".join(out)


def _pcapng_block(btype: int, body: bytes) -> bytes:
    body = body + b"\x00" * (-len(body) % 4)
    ln = 12 + len(body)
    return struct.pack("<II", btype, ln) + body + struct.pack("<I", ln)


def pcapng_bytes(frames: list[tuple[bytes, float]], tsresol_exp10: int = 6) -> bytes:
    shb = _pcapng_block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1))
    opts = b""
    if tsresol_exp10 != 6:
        opts = struct.pack("<HHB3x", 9, 1, tsresol_exp10) + struct.pack("<HH", 0, 0)
    idb = _pcapng_block(1, struct.pack("<HHI", 1, 0, 65535) + opts)
    out = [shb, idb]
    scale = 10**tsresol_exp10
    for frame, t in frames:
        ticks = int(round(t * scale))
        body = struct.pack("<IIIII", 0, ticks >> 32, ticks & 0xFFFFFFFF, len(frame), len(frame)) + frame
        out.append(_pcapng_block(6, body))
    return b"".join(out)


def _first_sac_sic(block: bytes) -> tuple[int, int]:
    """SAC, SIC of the block's first record (I048/010 comes first)."""
    i = 3
    while i < len(block) and block[i] & 1:
        i += 1
    i += 1
    return (block[i], block[i + 1]) if i + 1 < len(block) else (0, 0)


def frame_blocks(
    blocks: list[tuple[bytes, float]],
    framing: str,
    *,
    latency_s: float = 0.05,
    src_ips: list[bytes] | None = None,
) -> bytes:
    """Wrap data blocks in a framing: raw, final, pcap, pcapng."""
    if framing == "raw":
        return b"".join(b for b, _ in blocks)
    if framing == "final":
        return b"".join(final_record(b, (t + latency_s) % 86400.0) for b, t in blocks)
    if framing in ("pcap", "pcapng"):
        frames = []
        for i, (b, t) in enumerate(blocks):
            ip = src_ips[i] if src_ips else bytes([10, 0, *_first_sac_sic(b)])
            frames.append((udp_frame(b, ip, ident=i), t + latency_s))
        return pcap_bytes(frames) if framing == "pcap" else pcapng_bytes(frames)
    raise ValueError(framing)


def write_cat048(
    path,
    plots: pa.Table,
    sites: pa.Table,
    framing: str = "raw",
    **options,
) -> Path:
    """Write the plots as a CAT048 recording in ``framing``; returns the path.

    ``options`` go to :func:`encode_blocks` (max_records, block_seconds,
    mode_3a, edition, encoder) and :func:`frame_blocks` (latency_s).
    """
    frame_opts = {k: options.pop(k) for k in ("latency_s",) if k in options}
    blocks = encode_blocks(plots, sites, **options)
    path = Path(path)
    path.write_bytes(frame_blocks(blocks, framing, **frame_opts))
    return path


# --------------------------------------------------------------------------
# simulated plots


def simulate_plots(
    n: int = 300, seed: int = 7, start: str = "2024-03-09T23:50:00", span_s: float = 1200.0
) -> tuple[pa.Table, pa.Table]:
    """Plots from several radars spanning midnight, and their sites table."""
    rng = np.random.default_rng(seed)
    sites = pa.table(
        {
            "radar_id": ["R1", "R2", "R3", "R4"],
            "lat_deg": [50.0, 51.0, 49.5, 50.5],
            "lon_deg": [4.0, 5.0, 6.0, 3.0],
            "height_m": [100.0, 80.0, 300.0, 50.0],
            "sac": pa.array([25, 25, 7, 0], pa.int64()),
            "sic": pa.array([201, 202, 13, 255], pa.int64()),
        }
    )
    radar = rng.choice(["R1", "R2", "R3", "R4"], n)
    aircraft = rng.choice([f"{a:06X}" for a in rng.integers(0, 1 << 24, 40)], n).astype(object)
    aircraft[rng.random(n) < 0.1] = None
    t0 = np.datetime64(start, "us").astype(np.int64)
    t = np.sort(t0 + (rng.random(n) * span_s * 1e6).astype(np.int64))
    rng_m = rng.uniform(500.0, 250 * 1852.0, n)
    az = rng.uniform(0.0, 360.0, n)
    az[:8] = [0.0, 359.999, 359.9972, 0.0027, 180.0, 359.99999, 0.000001, 90.0]
    alt = rng.uniform(-300.0, 13000.0, n)
    alt[rng.random(n) < 0.1] = np.nan
    plots = pa.table(
        {
            "radar_id": pa.array(radar, pa.string()),
            "aircraft_id": pa.array(list(aircraft), pa.string()),
            "time": pa.array(t, pa.timestamp("us", tz="UTC")),
            "range_m": pa.array(rng_m),
            "azimuth_deg": pa.array(az),
            "altitude_m": pa.array(alt, mask=np.isnan(alt)),
        }
    )
    return plots, sites
