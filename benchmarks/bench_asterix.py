"""Benchmark ASTERIX CAT048 and CAT021 decoding.

Encodes ~200k simulated CAT048 records with libasterix (the test fixtures'
encoder) into 4 pcap files, then prints records/s for

* read_asterix on all 4 files one after the other in this process, and
* read_many over the 4 files with 2 processes;

and, to back the choice of decoder, records/s of the two candidate
libraries on the same records (and on the real sample's records when
/work/shared/samples/asterix is present): libasterix, pyasteryx with its
bundled specification, and pipeline.asterix.reader end to end.

and CAT021 (ADS-B) records/s of read_asterix end to end (records per
CPU-second of this process as well: wall time on a shared machine counts the
other processes' turns) on two raw files of libasterix-encoded records,
beside pyasteryx with its bundled 2.6 specification:

* "lean": edition 2.6, 010, 040, 080, 071, 131, 140, 145, 090, 210 in every
  record (what an ADS-B ground station sends, less the velocity items): one
  record layout;
* "mixed": tests/adsb_fixtures.mixed_cat021_records, every optional item
  present or not at random, 040 with 1-3 extents, items not read (220, 295
  compound, 250 repetitive) in a fifth to a third of the records: thousands
  of layouts, a worst case for decoding by layout.

    python benchmarks/bench_asterix.py [--records 200000] [--files 4] [--workers 2] [--keep DIR]
    python benchmarks/bench_asterix.py --cat021-only [--cat021-records 200000]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pyarrow as pa

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from asterix_fixtures import encode_blocks, frame_blocks  # noqa: E402

from pipeline.asterix import read_asterix, read_many  # noqa: E402

SAMPLE = Path("/work/shared/samples/asterix/cat_034_048.pcap")


def simulate(n: int, seed: int, start_s: float) -> tuple[pa.Table, pa.Table]:
    """n plots from 6 radars, 200 aircraft, one hour from start_s."""
    rng = np.random.default_rng(seed)
    radars = [f"R{i}" for i in range(6)]
    sites = pa.table({"radar_id": radars, "sac": [30] * 6, "sic": list(range(1, 7))})
    aircraft = np.array([f"{a:06X}" for a in rng.integers(0, 1 << 24, 200)])
    t = np.sort(start_s + rng.random(n) * 3600.0)
    plots = pa.table(
        {
            "radar_id": pa.array(rng.choice(radars, n)),
            "aircraft_id": pa.array(rng.choice(aircraft, n)),
            "time": pa.array((t * 1e6).astype(np.int64), pa.timestamp("us", tz="UTC")),
            "range_m": rng.uniform(1000.0, 250 * 1852.0, n),
            "azimuth_deg": rng.uniform(0.0, 360.0, n),
            "altitude_m": rng.uniform(300.0, 12500.0, n),
        }
    )
    return plots, sites


def _encode_file(args) -> str:
    path, n, seed = args
    plots, sites = simulate(n, seed, 1.7e9 + seed * 3600.0)
    blocks = encode_blocks(plots, sites, max_records=20, block_seconds=4.0, mode_3a=True)
    Path(path).write_bytes(frame_blocks(blocks, "pcap"))
    return path


def _rate(n: int, seconds: float) -> str:
    return f"{n / seconds:10,.0f} records/s  ({n:,} records in {seconds:.2f} s)"


def _libasterix_rate(blocks: list[bytes], limit: int) -> tuple[int, float]:
    import asterix.generated as gen
    from asterix.base import Bits, RawDatablock

    spec = gen.Cat_048_1_32
    n = 0
    t0 = time.perf_counter()
    for raw in blocks:
        for db in RawDatablock.parse(Bits.from_bytes(raw)):
            for rec in spec.cv_uap.parse(db.get_raw_records()):
                i040 = rec.get_item("040")
                i140 = rec.get_item("140")
                i010 = rec.get_item("010")
                if i040 is None or i140 is None or i010 is None:
                    continue
                i010.variation.get_item("SAC").as_uint()
                i140.variation.content.as_quantity("s")
                i040.variation.get_item("RHO").variation.content.as_quantity("NM")
                i040.variation.get_item("THETA").variation.content.as_quantity("°")
                for name in ("090", "070", "161", "220"):
                    rec.get_item(name)
                n += 1
        if n >= limit:
            break
    return n, time.perf_counter() - t0


def _pyasteryx_rate(blocks: list[bytes]) -> tuple[int, float]:
    from pyasteryx import Decoder

    dec = Decoder()
    n = 0
    t0 = time.perf_counter()
    for raw in blocks:
        for m in dec.decode(raw):
            it = m.items
            if "I048/040" in it:
                it["I048/010"]["SAC"], it["I048/140"]["ToD"], it["I048/040"]["RHO"]
                n += 1
    return n, time.perf_counter() - t0


def _cat048_blocks_of(path: Path) -> list[bytes]:
    """The CAT048 data blocks of a pcap written by frame_blocks / a real one."""
    from collections import Counter

    from pipeline.asterix.framing import iter_blocks, iter_chunks, oradis_blocks

    data = path.read_bytes()
    out = []
    for payload, _ in iter_chunks(data, "pcap", Counter()):
        ranges = oradis_blocks(payload) or [(0, len(payload))]
        for s0, e0 in ranges:
            for cat, s, e, _ in iter_blocks(payload, Counter(), s0, e0):
                if cat == 48:
                    out.append(bytes(payload[s:e]))
    return out


def compare_libraries(name: str, blocks: list[bytes], sites: pa.Table, tmp: Path) -> None:
    raw = tmp / f"{name}.raw"
    raw.write_bytes(b"".join(blocks))
    n, s = _libasterix_rate(blocks, limit=6000)
    print(f"  libasterix 0.36.3 (Cat_048_1_32)   {_rate(n, s)}")
    n, s = _pyasteryx_rate(blocks)
    print(f"  pyasteryx 0.3.0 (bundled spec)     {_rate(n, s)}")
    import datetime as dt

    t0 = time.perf_counter()
    r = read_asterix(raw, sites, dt.date(2024, 1, 1))
    s = time.perf_counter() - t0
    print(f"  pipeline.asterix.reader.read_asterix      {_rate(r.stats['CAT048 records'], s)}  -> {r.table.num_rows:,} rows")


def _cat021_file(tmp: Path, name: str, distinct: int, encode) -> bytes:
    """The data blocks of ``distinct`` records, encoded once (libasterix is slow) and kept in tmp."""
    path = tmp / f"cat021_{name}_{distinct}.raw"
    if not path.exists():
        t0 = time.perf_counter()
        path.write_bytes(encode(distinct))
        print(f"encoded {distinct:,} {name} CAT021 records with libasterix in {time.perf_counter() - t0:.1f} s")
    return path.read_bytes()


def _lean(n: int) -> bytes:
    from adsb_fixtures import encode_cat021_blocks, simulate_reports
    return b"".join(b for b, _ in encode_cat021_blocks(simulate_reports(n, seed=5), max_records=30))


def _mixed(n: int) -> bytes:
    from adsb_fixtures import cat021, mixed_cat021_records
    records, _ = mixed_cat021_records(n, seed=3, share_without_010=0.0)
    spec = cat021()
    return b"".join(spec.create(records[i:i + 30]).unparse().to_bytes() for i in range(0, n, 30))


def bench_cat021(n_records: int, tmp: Path) -> None:
    """CAT021: distinct records (20,000 lean, 5,000 mixed), repeated to n_records."""
    import datetime as dt

    from pyasteryx import Decoder

    sites = pa.table({"radar_id": ["A"], "sac": [1], "sic": [1]})
    for name, distinct, encode in (("lean", 20_000, _lean), ("mixed", 5_000, _mixed)):
        distinct = min(n_records, distinct)
        one = _cat021_file(tmp, name, distinct, encode)
        repeat = max(1, n_records // distinct)
        big = tmp / f"cat021_{name}_x{repeat}.raw"
        big.write_bytes(one * repeat)
        print(f"\nCAT021 {name}, {distinct * repeat:,} records ({big.stat().st_size / 1e6:.1f} MB raw), one process:")
        best = best_cpu = None
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            r = read_asterix(big, sites, dt.date(2026, 1, 15))
            s, c = time.perf_counter() - t0, time.process_time() - c0
            best = s if best is None else min(best, s)
            best_cpu = c if best_cpu is None else min(best_cpu, c)
        print(f"  pipeline.asterix read_asterix (best of 3)  {_rate(r.stats['CAT021 records'], best)}"
              f"  -> {r.adsb.num_rows:,} ADS-B rows")
        print(f"  ... per CPU-second of this process        {_rate(r.stats['CAT021 records'], best_cpu)}")
        dec = Decoder()
        t0 = time.process_time()
        n = sum(1 for _ in dec.iter_messages(one))
        print(f"  pyasteryx 0.3.0 per record (bundled 2.6)  {_rate(n, time.process_time() - t0)}  (CPU)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--records", type=int, default=200_000)
    ap.add_argument("--files", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, help="directory to keep (and reuse) the encoded files in")
    ap.add_argument("--cat021-records", type=int, default=200_000)
    ap.add_argument("--cat021-only", action="store_true", help="only the CAT021 benchmark")
    args = ap.parse_args()

    tmp_ctx = None
    if args.keep:
        tmp = args.keep
        tmp.mkdir(parents=True, exist_ok=True)
    else:
        tmp_ctx = tempfile.TemporaryDirectory(prefix="bench_asterix_")
        tmp = Path(tmp_ctx.name)
    if args.cat021_only:
        bench_cat021(args.cat021_records, tmp)
        if tmp_ctx is not None:
            tmp_ctx.cleanup()
        return
    per_file = args.records // args.files
    jobs = [(str(tmp / f"cat048_{i}_{per_file}.pcap"), per_file, i) for i in range(args.files)]
    todo = [j for j in jobs if not Path(j[0]).exists()]
    print(f"machine: {os.cpu_count()} CPUs, Python {sys.version.split()[0]}")
    if todo:
        t0 = time.perf_counter()
        workers = min(len(todo), os.cpu_count() or 1)
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as ex:
            list(ex.map(_encode_file, todo))
        elapsed = time.perf_counter() - t0
        print(f"encoded {len(todo) * per_file:,} records with libasterix into {len(todo)} pcap files in {elapsed:.1f} s")
    paths = [Path(j[0]) for j in jobs]
    _, sites = simulate(1, 0, 0.0)

    print("\nsingle process, read_asterix on each file in turn:")
    t0 = time.perf_counter()
    n = sum(read_asterix(p, sites).table.num_rows for p in paths)
    single = time.perf_counter() - t0
    print(f"  {_rate(n, single)}")

    print(f"\nread_many over {len(paths)} files with {args.workers} processes (spawn start-up included):")
    t0 = time.perf_counter()
    results = read_many(paths, sites, max_workers=args.workers)
    many = time.perf_counter() - t0
    print(f"  {_rate(sum(r.table.num_rows for r in results), many)}  (x{single / many:.2f} vs single)")

    print("\nlibraries on the simulated records (8 items each):")
    compare_libraries("simulated", _cat048_blocks_of(paths[0]), sites, tmp)
    if SAMPLE.exists():
        blocks = _cat048_blocks_of(SAMPLE) * 200
        sample_sites = pa.table(
            {"radar_id": [f"S{i}" for i in range(256)], "sac": [25] * 256, "sic": list(range(256))}
        )
        print(f"\nlibraries on the real sample's CAT048 records (~15 items each, x200 = {len(blocks):,} blocks):")
        compare_libraries("sample", blocks, sample_sites, tmp)
    bench_cat021(args.cat021_records, tmp)
    if tmp_ctx is not None:
        tmp_ctx.cleanup()


if __name__ == "__main__":
    main()
