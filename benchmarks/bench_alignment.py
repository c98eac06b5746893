"""Alignment-stage benchmark: CPU seconds of each pass over the plots, against the floor.

On simulated 12-radar archives (default 1 h and 6 h, seed 7) it measures, in a
child process per source tree and repeat (the trees alternating; best of
``--repeats`` per stage), with the
run's measurement model (refraction N0 = 315, the SQL height macros):
  * the floor: one plain DuckDB pass computing per (aircraft, window, radar)
    the count, averages and covariance of the plots;
  * forming the fragment groups (SQL, ``align.form_groups``);
  * the first alignment pass (``align.align``: plots read from DuckDB, kept in
    memory, corrected by biases of a first iteration, refraction chord,
    ECEF, sums, PCA, gate), a second pass on the kept plots with biases
    degrees and hundreds of metres away (a second iteration's steps: placed
    anew, or from the first pass's placement with a Newton step where the
    tree can: radars within 6 deg and 350 m), a late pass with the biases
    moved by 0.003 deg and 5 m since (a third iteration's step: placed from
    the second pass's placement where the tree can), and the pass over the
    plots alone (``align_plots.group_sums`` with the first biases again), and
    ``align.assemble`` alone on those sums (lines, noise fit, gate, cross-track; a call);
CPU seconds (process user + system, all threads) and wall seconds of each,
plots/s of a kept pass, peak RSS.  ``--base TREE`` (a checkout of another
version, e.g. ``git worktree add --detach /tmp/base main``) measures that
tree's package too and prints this/base CPU ratios side by side.
Usage: python benchmarks/bench_alignment.py [--hours 1,6] [--repeats 2] [--base TREE]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FLOOR_SQL = """
SELECT aircraft_id, CAST(floor(epoch_us(time) / 150000000) AS BIGINT) AS win, radar_id,
       count(*), avg(lat_deg), avg(lon_deg), avg(altitude_m),
       var_pop(lat_deg), var_pop(lon_deg), covar_pop(lat_deg, lon_deg)
FROM plots GROUP BY ALL
"""
STAGES = ("floor", "groups", "first_pass", "kept_pass", "late_pass", "kept_sums", "assemble")


def _timed(fn):
    """(result, cpu_s, wall_s) of ``fn()``; CPU of the whole process (DuckDB's and numpy's threads)."""
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.perf_counter() - w


def measure(db: Path, repeats: int) -> dict:
    """Best-of-``repeats`` CPU and wall seconds of each stage on ``db`` (read-only), in this process."""
    import numpy as np
    from pipeline.estimate import align, align_plots, heights
    from pipeline.estimate.measurement import height_model_of, refraction_of
    from pipeline.estimate.model import Biases, Network
    from pipeline.settings import RunSettings
    from pipeline.store import db as store
    from pipeline.store.sites import load_sites
    # What the run imports on a thread while the groups form (align.PREFETCH_MODULES), imported
    # here first: otherwise its CPU lands in the stage that happens to run beside it.
    for name in ("scipy.special", "pandas"):
        __import__(name)
    con = store.connect(db, read_only=True)
    settings = RunSettings()
    heights.register_sql(con, height_model_of(settings))
    net = Network(load_sites(con), refraction=refraction_of(settings))
    n = con.sql("SELECT count(*) FROM plots").fetchall()[0][0]
    con.sql(FLOOR_SQL).fetchall()          # warm the buffer pool for all
    # Biases of a few tenths of a degree and 100 m, as in a first iteration: the correction is not free.
    rng = np.random.default_rng(0)
    b = Biases(rng.uniform(-0.3, 0.3, len(net)), rng.uniform(-100, 100, len(net)), np.zeros(len(net)))
    b2 = Biases(b.azimuth_deg + rng.uniform(-3, 3, len(net)), b.range_m + rng.uniform(-500, 500, len(net)),
                np.zeros(len(net)))
    b3 = Biases(b2.azimuth_deg + 0.003, b2.range_m + 5.0, np.zeros(len(net)))
    best = {k: (float("inf"), float("inf")) for k in STAGES}

    def sums():
        cols, g_radar = align.group_table(con, net)
        return cols, g_radar, align_plots.group_sums(con, align.window_params(settings), settings, net, b,
                                                     g_radar, int(cols["n_plots"].sum()))

    def assemble():
        # The lines from the sums alone (noise model fitted, as in an iteration), several times:
        # a call is a few tenths of a second.
        (cols, g_radar, s), frags = kept
        for _ in range(3):
            out = align.assemble(net, settings, cols["fid"].astype(np.int64), g_radar, s, frags)
        return out
    for _ in range(repeats):
        steps = {"floor": lambda: con.sql(FLOOR_SQL).fetchall(),
                 "groups": lambda: align.form_groups(con, settings),
                 "first_pass": lambda: align.align(con, net, b, settings),
                 "kept_pass": lambda: align.align(con, net, b2, settings),
                 "late_pass": lambda: align.align(con, net, b3, settings), "kept_sums": sums,
                 "assemble": assemble}
        for k in STAGES:
            out, cpu, wall = _timed(steps[k])
            if k == "kept_pass":
                al = out
            elif k == "kept_sums":
                kept = out, align.fragment_table(con)
            elif k == "assemble":
                cpu, wall = cpu / 3, wall / 3
            best[k] = (min(best[k][0], cpu), min(best[k][1], wall))
    con.close()
    return {"plots": n, "aligned_plots": int(al.g_n.sum()), "fragments": al.n_fragments,
            "used": int(al.f_used.sum()), "cpu_s": {k: v[0] for k, v in best.items()},
            "wall_s": {k: v[1] for k, v in best.items()},
            "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _child(tree: str | None, db: Path, repeats: int) -> dict:
    """:func:`measure` in a child process on ``tree``'s package (None: this tree's)."""
    # This module puts its own tree first on import: ``tree`` goes before it afterwards.
    code = (f"import sys, json; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"import bench_alignment as b; " + (f"sys.path.insert(0, {tree!r}); " if tree else "") +
            f"import pipeline; from pathlib import Path; "
            f"print(json.dumps({{**b.measure(Path({str(db)!r}), {repeats}), 'package': pipeline.__file__}}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"the measurement of {tree or 'this tree'} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    from _data import simulated_db
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", default="1,6")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--base", default=None, help="another source tree to measure side by side")
    args = ap.parse_args()
    trees = [("base", args.base), ("this", None)] if args.base else [("this", None)]
    for hours in (float(h) for h in args.hours.split(",")):
        db = simulated_db(hours)
        rows: dict = {}
        for _ in range(args.repeats):          # the trees alternate, so both see the same machine
            for name, tree in trees:
                r = _child(tree, db, 1)
                if name in rows:
                    for key in ("cpu_s", "wall_s"):
                        r[key] = {k: min(v, rows[name][key][k]) for k, v in r[key].items()}
                    r["rss_mb"] = max(r["rss_mb"], rows[name]["rss_mb"])
                rows[name] = r
        for name, r in rows.items():
            c, w = r["cpu_s"], r["wall_s"]
            print(f"{hours:g} h {name} ({Path(r['package']).parents[1]}): {r['plots']:,} plots ({r['aligned_plots']:,} aligned); CPU s: floor "
                  f"{c['floor']:.2f}, groups {c['groups']:.2f}, first pass {c['first_pass']:.2f}, kept pass "
                  f"{c['kept_pass']:.2f}, late pass {c['late_pass']:.2f}, of which the sums over the kept plots {c['kept_sums']:.2f} (wall "
                  f"{w['kept_sums']:.2f} s = {r['aligned_plots'] / w['kept_sums'] / 1e6:.2f} M plots/s); kept "
                  f"pass / floor CPU {c['kept_pass'] / c['floor']:.2f}; assemble alone (the lines from the sums, noise fitted) CPU "
                  f"{c['assemble']:.3f} s, wall {w['assemble']:.3f} s a call; {r['fragments']:,} fragments, {r['used']:,} used; "
                  f"peak RSS {r['rss_mb']:.0f} MB", flush=True)
        if args.base:
            b, t = rows["base"]["cpu_s"], rows["this"]["cpu_s"]
            print(f"{hours:g} h this/base CPU: " + ", ".join(f"{k.replace('_', ' ')} {t[k] / b[k]:.2f}"
                                                          for k in STAGES[1:]), flush=True)


if __name__ == "__main__":
    main()
