"""The bias solve alone (``solve.solve_increment``), its variants side by side on a run's own inputs.

It calibrates a cached simulated archive once (read-only connection: the
store is not written), keeps the inputs of each of the run's
``solve_increment`` calls, and replays them, alternating the variants,
``--repeats`` times; it prints per variant the best wall and CPU seconds
(all threads) of the run's solves and their ratios to the first variant,
and the largest differences of each variant's increments from the first's.

Variants: ``before`` (the previous release's configuration: the model's two
parts on two threads, the normal equations in one piece, every increment's
layout made anew), ``threads`` (the default: normal equations in two halves
of the fragments on two threads, the model's derivatives in cache-sized
pieces, the layout taken over from the previous increment); ``before-1`` and
``serial``: the same two on one thread (CPU seconds without the threads'
contention on a loaded machine).  (The model's origin taken from the
alignment's centroids is not a switch: every variant has it.)
Usage: python benchmarks/bench_solve.py [--hours 6] [--repeats 5]
"""
from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.estimate import solve, solve_base, solve_jacobian, solve_normal  # noqa: E402

SERIAL = {(solve_normal, "PARALLEL_GROUPS"): 10 ** 12, (solve_base, "MODEL_PARALLEL_GROUPS"): 10 ** 12}
BEFORE = {(solve_jacobian, "PIECE_GROUPS"): 10 ** 12, (solve_base, "GROUP_MADE"): ()}
VARIANTS = {
    "before": {**BEFORE, (solve_normal, "PARALLEL_GROUPS"): 10 ** 12},
    "threads": {},
    "before-1": {**BEFORE, **SERIAL},
    "serial": SERIAL,
}


def captured_calls(db: Path) -> list[bytes]:
    """The pickled (args, kwargs) of each solve_increment call of a calibration of ``db``."""
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    from pipeline.store.db import connect
    calls, real = [], solve.solve_increment

    def keep(*args, **kwargs):
        # Before the call (it fills the run's joint terms); the previous increment is the replay's own.
        calls.append(pickle.dumps((args, {n: v for n, v in kwargs.items() if n != "previous"})))
        return real(*args, **kwargs)
    solve.solve_increment = keep
    con = connect(db, read_only=True)
    try:
        settings = RunSettings()
        run_mod.calibrate(con, run_mod.measured_network(con, settings), settings)
    finally:
        con.close()
        solve.solve_increment = real
    return calls


def replay(calls: list[bytes], variant: dict) -> tuple[float, float, list]:
    """(wall s, CPU s, increments) of the run's solves under ``variant`` (module attributes set)."""
    saved = {key: getattr(*key) for key in variant}
    for (module, name), value in variant.items():
        setattr(module, name, value)
    try:
        wall = cpu = 0.0
        out = []
        for blob in calls:
            args, kwargs = pickle.loads(blob)
            kwargs["previous"] = out[-1] if out else None
            c, t = time.process_time(), time.perf_counter()
            out.append(solve.solve_increment(*args, **kwargs))
            wall, cpu = wall + time.perf_counter() - t, cpu + time.process_time() - c
        return wall, cpu, out
    finally:
        for (module, name), value in saved.items():
            setattr(module, name, value)


def largest_differences(a: list, b: list) -> str:
    """Biases (deg, m), covariances relative to their diagonal's scale, between two runs' increments."""
    d_az = max(float(np.max(np.abs(x.delta.azimuth_deg - y.delta.azimuth_deg))) for x, y in zip(a, b))
    d_r = max(float(np.max(np.abs(x.delta.range_m - y.delta.range_m))) for x, y in zip(a, b))
    d_cov = 0.0
    for x, y in zip(a, b):
        scale = np.sqrt(np.outer(np.diag(x.cov), np.diag(x.cov)))
        ok = np.isfinite(x.cov) & (scale > 0)
        d_cov = max(d_cov, float(np.max(np.abs(x.cov - y.cov)[ok] / scale[ok], initial=0.0)))
    return f"azimuth {d_az:.1e} deg, range {d_r:.1e} m, covariance {d_cov:.1e} relative"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=5)
    opts = ap.parse_args()
    from _data import simulated_db
    db = simulated_db(opts.hours)
    calls = captured_calls(db)
    best = {name: (np.inf, np.inf) for name in VARIANTS}
    results = {}
    for _ in range(opts.repeats):
        for name, variant in VARIANTS.items():
            wall, cpu, out = replay(calls, variant)
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
            results[name] = out
    first = next(iter(VARIANTS))
    print(f"{db}: {len(calls)} solve_increment calls, {results[first][0].n_groups_used} groups used; "
          f"best of {opts.repeats}")
    for name, (wall, cpu) in best.items():
        print(f"  {name:8s} wall {wall:.3f} s ({wall / best[first][0]:.2f}), CPU {cpu:.3f} s "
              f"({cpu / best[first][1]:.2f})"
              + ("" if name == first else f"; vs {first}: {largest_differences(results[first], results[name])}"))


if __name__ == "__main__":
    main()
