"""End-to-end `radalign run` benchmark against the floor, on simulated 12-radar days.

For each archive length (default 6 h and 24 h of the default scenario, seed 7)
it measures, alternating and best of ``--repeats``:

* the run: the ``radalign run`` command in a child process on a fresh copy of
  the store, process start and imports included; wall time, CPU seconds
  (user + system of the child) and peak RSS;
* the floor: one DuckDB aggregation pass over the same plots (per aircraft,
  fragment window and radar: count, means and covariances), in a child, on a
  warm store: wall time and CPU seconds.

It prints plots/s (stored plots over the run's wall time) and run/floor, by
wall and by CPU, side by side (wall time is noisy on a shared machine; the
CPU ratio is the steadier figure).  Targets (issue 14): >= 500k plots/s on
6 h and >= 800k plots/s on 24 h end to end on 2 cores, peak RSS <= 2 GB.

``--base TREE`` (a checkout of another version, e.g. ``git worktree add
/tmp/base main``) runs that tree's ``radalign run`` too, alternating with
this tree's on the same archive, and prints both with their CPU ratio;
``--check`` first runs both trees' calibration on a small seeded
simulation (8 radars, 0.5 h, seed 5) and prints the largest differences of
their biases, covariances, global parameters and clock offsets.
``--check-hours H`` compares on the H-hour archive instead.  Both print the
CPU seconds of the two trees' bias solves (``solve_increment``) side by side.
Usage: python benchmarks/bench_run.py [--hours 6,24] [--repeats 1] [--base TREE [--check [--check-hours H]]]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FLOOR_SQL = """
SELECT aircraft_id, CAST(floor(epoch_us(time) / 150000000) AS BIGINT) AS win, radar_id,
       count(*), avg(range_m), avg(azimuth_deg), avg(altitude_m),
       var_pop(range_m), var_pop(azimuth_deg), covar_pop(range_m, azimuth_deg)
FROM plots GROUP BY ALL
"""


def _measured(cmd: list[str]) -> dict:
    """Run ``cmd`` in a child: its wall time, CPU seconds (user + sys), peak RSS (MB) and stdout."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        _, status, use = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err.read()[-2000:]}")
        return {"wall_s": wall, "cpu_s": use.ru_utime + use.ru_stime, "rss_mb": use.ru_maxrss / 1024.0,
                "stdout": out.read()}


def floor_child(db: str) -> None:
    """One aggregation pass over the plots after a warm-up pass; prints its wall and CPU seconds."""
    import duckdb
    con = duckdb.connect(db, read_only=True)
    con.sql(FLOOR_SQL).fetchall()
    t, c = time.perf_counter(), time.process_time()
    rows = len(con.sql(FLOOR_SQL).fetchall())
    print(json.dumps({"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c, "rows": rows}))


def radalign_cmd(tree: str | None = None) -> list[str]:
    """The run command: this environment's ``radalign``, or ``tree``'s package by ``python -m``."""
    if tree is not None:
        return [sys.executable, "-c", f"import sys; sys.path.insert(0, {tree!r}); "
                                      f"from pipeline.cli import main; sys.argv[0] = 'radalign'; main()"]
    exe = Path(sys.executable).with_name("radalign")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "pipeline.cli"]


def results_child(tree: str, db: str) -> None:
    """Calibrate ``db`` in-process with ``tree``'s package; print its results as JSON."""
    sys.path.insert(0, tree)
    import numpy as np
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    from pipeline.store.db import connect
    from pipeline.estimate import solve
    solve_cpu = [0.0]
    real_solve = solve.solve_increment

    def timed_solve(*args, **kwargs):       # CPU seconds of the bias solves (all threads)
        c = time.process_time()
        try:
            return real_solve(*args, **kwargs)
        finally:
            solve_cpu[0] += time.process_time() - c
    solve.solve_increment = timed_solve
    con = connect(db, read_only=True)
    s = RunSettings()
    out = run_mod.calibrate(con, run_mod.measured_network(con, s), s)
    inc, t = out.increment, out.timing
    print(json.dumps({"package": run_mod.__file__, "azimuth_deg": out.biases.azimuth_deg.tolist(),
                      "range_m": out.biases.range_m.tolist(), "bias_var": np.nan_to_num(np.diag(inc.cov)).tolist(),
                      "global_delta": inc.global_delta.tolist(), "clock_s": np.nan_to_num(t.offset_s).tolist(),
                      "clock_sigma_s": np.nan_to_num(t.sigma_s).tolist(),
                      "pair_offset_s": np.nan_to_num(t.pair_offset_s).tolist(),
                      "iterations": len(out.iterations), "fragments_used": int(inc.n_fragments_used),
                      "solve_cpu_s": solve_cpu[0]}))


def check(base: str, hours: float | None = None) -> None:
    """Both trees' results on a small seeded simulation (or the ``hours`` archive), and their
    largest differences; the CPU seconds of their bias solves side by side."""
    import numpy as np
    from _data import CACHE, simulated_db
    from pipeline import sim
    from pipeline.store import ingest
    folder = CACHE / "check-8r-0.5h-seed5"
    db = folder / "radalign.duckdb" if hours is None else simulated_db(hours)
    if not db.exists():
        sim.simulate(folder, seed=5, n_radars=8, hours=0.5)
        ingest.ingest(folder / "building.duckdb", [str(folder / "plots.parquet")], folder / "sites.csv")
        (folder / "building.duckdb").rename(db)
    here = str(Path(__file__).resolve().parents[1])
    res = [json.loads(_measured([sys.executable, __file__, "--results", t, str(db)])["stdout"].splitlines()[-1])
           for t in (base, here)]
    print(f"results on {db}, base {res[0]['package']} against {res[1]['package']}: largest |difference|")
    cpu = [r.pop("solve_cpu_s", float("nan")) for r in res]
    print(f"  bias solve CPU s: base {cpu[0]:.2f}, this {cpu[1]:.2f}, this/base {cpu[1] / cpu[0]:.2f}")
    for key in res[0]:
        if key == "package":
            continue
        a, b = np.asarray(res[0][key], dtype=float), np.asarray(res[1][key], dtype=float)
        diff = float(np.max(np.abs(a - b))) if a.shape == b.shape and a.size else float("nan")
        print(f"  {key:15s} {diff:.3e}" + ("" if a.shape == b.shape else "  (shapes differ)"))


def bench(hours: float, repeats: int, tree: str | None = None) -> dict:
    from _data import CACHE, fresh_copy, simulated_db
    src = simulated_db(hours)
    import duckdb
    con = duckdb.connect(str(src), read_only=True)
    stored = con.sql("SELECT count(*) FROM plots").fetchall()[0][0]
    con.close()
    db = CACHE / f"run-{hours:g}h-{os.getpid()}.duckdb"   # one per process: benchmarks may run side by side
    best_run, best_floor = None, None
    for _ in range(repeats):
        fl = json.loads(_measured([sys.executable, __file__, "--floor", str(src)])["stdout"].splitlines()[-1])
        if best_floor is None or fl["cpu_s"] < best_floor["cpu_s"]:
            best_floor = fl
        fresh_copy(src, db)          # a fresh copy: each run starts with no runs
        run = _measured(radalign_cmd(tree) + ["run", "--db", str(db)])
        if best_run is None or run["cpu_s"] < best_run["cpu_s"]:
            best_run = run
    db.unlink(missing_ok=True)
    return {"hours": hours, "plots": stored, "run": best_run, "floor": best_floor}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", default="6,24")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--base", default=None, help="another source tree to measure side by side")
    ap.add_argument("--check", action="store_true", help="with --base: compare results first")
    ap.add_argument("--check-hours", type=float, default=None,
                    help="with --check: compare on the HOURS archive instead of the small simulation")
    ap.add_argument("--floor", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--results", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.floor:
        floor_child(args.floor)
        return
    if args.results:
        results_child(*args.results)
        return
    if args.check and args.base:
        check(args.base, args.check_hours)
    print(f"radalign run vs the floor (one DuckDB aggregation pass), 12 radars; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'hours':>5} {'plots':>11} {'run wall':>8} {'run cpu':>7} {'kplots/s':>8} {'RSS MB':>6} "
          f"{'floor wall':>10} {'floor cpu':>9} {'run/floor wall':>14} {'run/floor cpu':>13}")
    for h in (float(x) for x in args.hours.split(",")):
        trees = [("base", args.base), ("this", None)] if args.base else [("", None)]
        rows = {}
        for _ in range(args.repeats):       # alternating: the trees see the same load
            for label, tree in trees:
                r = bench(h, 1, tree)
                if label not in rows or r["run"]["cpu_s"] < rows[label]["run"]["cpu_s"]:
                    rows[label] = r
        for label, _tree in trees:
            r = rows[label]
            run, fl = r["run"], r["floor"]
            print(f"{h:>5g} {r['plots']:>11,} {run['wall_s']:>8.1f} {run['cpu_s']:>7.1f} "
                  f"{r['plots'] / run['wall_s'] / 1e3:>8.0f} {run['rss_mb']:>6.0f} {fl['wall_s']:>10.2f} "
                  f"{fl['cpu_s']:>9.2f} {run['wall_s'] / fl['wall_s']:>14.1f} {run['cpu_s'] / fl['cpu_s']:>13.1f}"
                  f"  {label} (load {os.getloadavg()[0]:.1f})", flush=True)
        if args.base:
            print(f"{h:>5g} h: this/base CPU {rows['this']['run']['cpu_s'] / rows['base']['run']['cpu_s']:.2f}, "
                  f"wall {rows['this']['run']['wall_s'] / rows['base']['run']['wall_s']:.2f}", flush=True)


if __name__ == "__main__":
    main()
