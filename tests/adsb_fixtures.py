"""Test fixtures: ASTERIX CAT021 (ADS-B) recordings encoded with libasterix.

``write_cat021(path, reports, framing)`` turns ADS-B reports (the
``adsb_reports`` columns aircraft_id, time, lat_deg, lon_deg,
geometric_altitude_m, optional pressure_altitude_ft, nacp, nic) into a
recording.  Each record carries I021/010, 040, 080, 071 (or 073 with
``time_item="073"``), 131 (or 130 with ``high_res=False``), 140 (when the
height is not null), 145 (when the pressure altitude is not null), 090 (NIC
and, in a second extent, NACp) and 210 (VN = 2, DO-260B).  The framing
around the data blocks is the CAT048 fixtures' (:mod:`asterix_fixtures`).

Quantisation (:func:`quantise_adsb`), so that tests know what to expect:
time of day round(seconds x 128); latitude/longitude round(deg / 180 x 2^30)
(2^23 for I021/130); geometric height round(m / 0.3048 / 6.25); flight level
round(ft / 25).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from asterix_fixtures import frame_blocks

DEFAULT_EDITION = "Cat_021_2_6"
_DAY_US = 86_400_000_000


def cat021(edition: str = DEFAULT_EDITION):
    import asterix.generated as gen
    return getattr(gen, edition)


def _column(t: pa.Table, name: str) -> np.ndarray:
    if name not in t.column_names:
        return np.full(t.num_rows, np.nan)
    return np.asarray(t.column(name).to_numpy(zero_copy_only=False), dtype=float)


def quantise_adsb(reports: pa.Table, high_res: bool = True) -> dict[str, np.ndarray]:
    """The raw CAT021 values write_cat021 encodes for each report."""
    t_us = reports.column("time").cast(pa.timestamp("us", tz="UTC")).cast(pa.int64()).to_numpy()
    day = t_us // _DAY_US
    tod128 = np.rint((t_us - day * _DAY_US) * 128 / 1e6).astype(np.int64)
    day, tod128 = day + tod128 // (86400 * 128), tod128 % (86400 * 128)
    bits = 30 if high_res else 23
    lat = np.rint(_column(reports, "lat_deg") / 180.0 * 2**bits).astype(np.int64)
    lon = np.rint(_column(reports, "lon_deg") / 180.0 * 2**bits).astype(np.int64)
    h = _column(reports, "geometric_altitude_m")
    hgt = np.where(np.isfinite(h), np.rint(np.nan_to_num(h) / 0.3048 / 6.25), np.nan)
    p = _column(reports, "pressure_altitude_ft")
    fl4 = np.where(np.isfinite(p), np.rint(np.nan_to_num(p) / 25.0), np.nan)
    return {"t_us": t_us, "day": day, "tod128": tod128, "lat": lat, "lon": lon, "hgt": hgt, "fl4": fl4,
            "deg_lsb": 180.0 / 2**bits}


def encode_cat021_blocks(reports: pa.Table, *, sac: int = 40, sic: int = 1, max_records: int = 30,
                         edition: str = DEFAULT_EDITION, high_res: bool = True,
                         time_item: str = "071") -> list[tuple[bytes, float]]:
    """Data blocks (bytes, last report's time in seconds since 1970), reports in time order."""
    spec = cat021(edition)
    q = quantise_adsb(reports, high_res)
    ids = reports.column("aircraft_id").to_pylist()
    nacp = _column(reports, "nacp")
    nic = _column(reports, "nic")
    order = np.argsort(q["t_us"], kind="stable")
    blocks, pending = [], []
    for k, i in enumerate(order):
        i = int(i)
        items = {
            "010": (("SAC", sac), ("SIC", sic)),
            "040": ((("ATP", 1), ("ARC", 1), 0, 0, None),),     # 24-bit address, 25 ft altitude
            "080": int(ids[i], 16),
            time_item: int(q["tod128"][i]),
            ("131" if high_res else "130"): (("LAT", int(q["lat"][i])), ("LON", int(q["lon"][i]))),
            "210": ((0, ("VNS", 0), ("VN", 2), ("LTT", 2))),
        }
        if np.isfinite(q["hgt"][i]):
            items["140"] = int(q["hgt"][i])
        if np.isfinite(q["fl4"][i]):
            items["145"] = int(q["fl4"][i])
        if np.isfinite(nic[i]):
            second = (("NICBARO", 1), ("SIL", 3), ("NACP", int(nacp[i])), None) if np.isfinite(nacp[i]) else None
            first = ((("NUCRNACV", 1), ("NUCPNIC", int(nic[i])), None),)
            items["090"] = first + ((second,) if second else ())
        pending.append(spec.cv_record.create(items))
        if len(pending) >= max_records or k == len(order) - 1:
            blocks.append((spec.create(pending).unparse().to_bytes(), q["t_us"][i] / 1e6))
            pending = []
    return blocks


def write_cat021(path, reports: pa.Table, framing: str = "raw", **options) -> Path:
    """Write the reports as a CAT021 recording in ``framing``; returns the path."""
    frame_opts = {k: options.pop(k) for k in ("latency_s",) if k in options}
    path = Path(path)
    path.write_bytes(frame_blocks(encode_cat021_blocks(reports, **options), framing, **frame_opts))
    return path


def simulate_reports(n: int, seed: int = 0, start_s: float = 1.768464e9, n_aircraft: int = 40) -> pa.Table:
    """n ADS-B reports of n_aircraft aircraft over 10 minutes, random but plausible values."""
    rng = np.random.default_rng(seed)
    addresses = np.array([f"{a:06X}" for a in rng.choice(1 << 24, n_aircraft, replace=False)])
    t = np.sort(start_s + rng.random(n) * 600.0)
    return pa.table({
        "aircraft_id": pa.array(rng.choice(addresses, n)),
        "time": pa.array((t * 1e6).astype(np.int64), pa.timestamp("us", tz="UTC")),
        "lat_deg": rng.uniform(-60.0, 70.0, n),
        "lon_deg": rng.uniform(-179.0, 179.0, n),
        "geometric_altitude_m": rng.uniform(-100.0, 13000.0, n),
        "pressure_altitude_ft": np.rint(rng.uniform(0.0, 41000.0, n)),
        "nacp": rng.integers(5, 12, n).astype(np.int16),
        "nic": rng.integers(5, 12, n).astype(np.int16),
    })


def mixed_cat021_records(n: int, seed: int = 0, edition: str = DEFAULT_EDITION,
                         share_without_010: float = 0.1) -> tuple[list, list[dict]]:
    """n libasterix CAT021 records of varied layouts, and the raw values each carries.

    Per record, at random: I021/010 (missing in ``share_without_010`` of them; a
    raw recording's blocks are found by their first record's I021/010, so
    benchmarks that frame many blocks back to back want 0), I021/040 with one to three
    extents, I021/080 (missing in a few), I021/131 or 130 (or neither),
    any subset of 071, 073, 077, optional 140 (sometimes its "greater than"
    code 0x7FFF), 145, 090 with one or two extents, 210 with VN 0 to 2, and
    items we do not read: 161, 015, 220 (compound), 250 (repetitive), 295
    (compound).  Returns (libasterix records, per record a dict of the raw
    values put in: "addr", "sac", "sic", "lat", "lon" (in the item's LSBs),
    "pos" ("131"/"130"), "071"/"073"/"077", "hgt", "fl", "nuc", "nacp", "vn";
    keys absent when the item is).
    """
    spec = cat021(edition)
    rng = np.random.default_rng(seed)
    records, values = [], []
    for k in range(n):
        items, v = {}, {}
        if rng.random() >= share_without_010:
            v["sac"], v["sic"] = int(rng.integers(0, 256)), int(rng.integers(0, 256))
            items["010"] = (("SAC", v["sac"]), ("SIC", v["sic"]))
        items["040"] = tuple(int(x) for x in rng.integers(0, 128, int(rng.integers(1, 4))))
        if rng.random() < 0.95:
            v["addr"] = int(rng.integers(0, 1 << 24))
            items["080"] = v["addr"]
        u = rng.random()
        if u < 0.95:
            v["pos"] = "131" if u < 0.6 else "130"
            bits = 30 if v["pos"] == "131" else 22    # |latitude| <= 90 deg
            v["lat"], v["lon"] = (int(x) for x in rng.integers(-(1 << (bits - 1)), 1 << (bits - 1), 2))
            v["lon"] *= 2
            items[v["pos"]] = (("LAT", v["lat"]), ("LON", v["lon"]))
        for t in ("071", "073", "077"):
            if rng.random() < 0.45:
                v[t] = 10 * 3600 * 128 + 64 * k + int(rng.integers(0, 64))   # from 10:00, 2 reports/s
                items[t] = v[t]
        if rng.random() < 0.8:
            v["hgt"] = 0x7FFF if rng.random() < 0.05 else int(rng.integers(-200, 8000))
            items["140"] = v["hgt"]
        if rng.random() < 0.8:
            v["fl"] = int(rng.integers(-48, 1700))
            items["145"] = v["fl"]
        if rng.random() < 0.85:
            v["nuc"] = int(rng.integers(0, 16))
            first = ((("NUCRNACV", 1), ("NUCPNIC", v["nuc"]), None),)
            if rng.random() < 0.6:
                v["nacp"] = int(rng.integers(0, 16))
                first += ((("NICBARO", 1), ("SIL", 2), ("NACP", v["nacp"]), None),)
            items["090"] = first
        if rng.random() < 0.7:
            v["vn"] = int(rng.integers(0, 3))
            items["210"] = (0, ("VNS", 0), ("VN", v["vn"]), ("LTT", 2))
        if rng.random() < 0.3:
            items["161"] = int(rng.integers(0, 4096))
        if rng.random() < 0.3:
            items["015"] = int(rng.integers(0, 256))
        if rng.random() < 0.3:
            items["220"] = {"WS": int(rng.integers(0, 300)), "TMP": int(rng.integers(-200, 200))}
        if rng.random() < 0.2:
            items["250"] = [int(x) for x in rng.integers(0, 1 << 62, int(rng.integers(1, 4)))]
        if rng.random() < 0.3:
            items["295"] = {"AOS": 3, "GH": 4, "SCC": 9}
        records.append(spec.cv_record.create(items))
        values.append(v)
    return records, values


def simulated_adsb_store(folder: Path, sim: dict, fraction: float = 0.75, name: str = "s.duckdb") -> Path:
    """Simulate ``sim`` (ScenarioConfig keywords) with ADS-B for ``fraction`` of the aircraft
    into ``folder``/sim and ingest its plots and ADS-B reports into a new store; its path."""
    from pipeline import sim as simulate
    from pipeline.store import adsb as adsb_store, ingest
    simulate.simulate(folder / "sim", adsb_fraction=fraction, **sim)
    db = folder / name
    ingest.ingest(db, [str(folder / "sim" / "plots.parquet")], folder / "sim" / "sites.csv")
    adsb_store.ingest_adsb(db, [str(folder / "sim" / "adsb.parquet")])
    return db
