"""CPU seconds of a run's final write on the 6 h archive, by step: result tables, inserts, COMMIT.

    .venv/bin/python benchmarks/bench_finish.py [--hours 6] [--repeats 3] [--tree PATH]

Calibrates once (read-only, on a copy of the cached archive), then on a fresh
copy of the store per repeat builds the result tables
(:func:`pipeline.results.result_tables`), inserts them
(:func:`pipeline.results.insert_result_tables`) and commits, printing each
step's process CPU seconds (all threads), those of the calling thread and wall
seconds, best of the repeats, and the bytes the store file grew by.  The steps
run with the tree's own final-write settings (``run.FINISH_CONFIG`` on one
thread, ``run.FINISH_INSERT_THREADS`` where the tree has it).  ``--tree``:
measure another checkout's package instead (e.g. the base of a change), same
archive and steps.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

_TREE = sys.argv[sys.argv.index("--tree") + 1] if "--tree" in sys.argv else None
sys.path.insert(0, _TREE or str(Path(__file__).resolve().parents[1]))

from pipeline import results, run as run_mod                    # noqa: E402
from pipeline.settings import RunSettings                       # noqa: E402
from pipeline.store.db import connect                           # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _data import CACHE, fresh_copy                             # noqa: E402


def _timed(fn):
    """fn's result, process CPU s (all threads), the calling thread's CPU s and wall s."""
    c, m, t = time.process_time(), time.thread_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.thread_time() - m, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tree", default=None, help="checkout whose package is measured (default: this one)")
    args = ap.parse_args()
    src = CACHE / f"sim-{args.hours:g}h-seed7" / "radalign.duckdb"
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "finish.duckdb"
        fresh_copy(src, db)
        settings = RunSettings()
        con = connect(db, read_only=True)
        try:
            output = run_mod.calibrate(con, run_mod.measured_network(con, settings), settings, lambda s: None, None)
        finally:
            con.close()
        best: dict[str, tuple[float, float, float]] = {}
        # The tree's own settings (a base tree before them inserts on one thread, no keyword).
        config = {"threads": 1, **getattr(run_mod, "FINISH_CONFIG", {})}
        threads = getattr(run_mod, "FINISH_INSERT_THREADS", None)
        insert_kw = {} if threads is None else {"threads": threads}
        for _ in range(args.repeats):
            fresh_copy(src, db)
            run_id = run_mod.start_run(db, settings)
            connect(db).close()                 # migrations (if any) outside the measured steps
            size_before = db.stat().st_size
            tables, *tab = _timed(lambda: results.result_tables(run_id, output))
            con = connect(db, config=config)
            try:
                con.execute("BEGIN TRANSACTION")
                _, *ins = _timed(lambda: results.insert_result_tables(con, tables, **insert_kw))
                _, *com = _timed(lambda: con.execute("COMMIT"))
            finally:
                con.close()
            grown = db.stat().st_size - size_before
            # The tree's own final write as a run does it (tables, its connection settings, insert,
            # COMMIT, the summary read back), on a fresh copy.
            fresh_copy(src, db)
            run_id = run_mod.start_run(db, settings)
            connect(db).close()
            _, *fin = _timed(lambda: run_mod._finish(db, run_id, "success", None, output, {}, summary=True))
            for name, step in (("result_tables", tab), ("insert", ins), ("commit", com),
                               ("run._finish", fin)):
                if name not in best or step[0] < best[name][0]:
                    best[name] = tuple(step)
    rows = sum(t.num_rows for t in tables.values())
    print(f"{run_mod.__file__}: {args.hours:g} h, {rows:,} result rows, store file +{grown / 1e6:.1f} MB; "
          f"best of {args.repeats}: step CPU s, of it the calling thread's (wall s)")
    for name, (cpu, own, wall) in best.items():
        print(f"  {name:<14} {cpu:6.3f}  {own:6.3f} ({wall:.3f})")


if __name__ == "__main__":
    main()
