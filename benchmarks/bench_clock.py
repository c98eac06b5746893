"""The clock stage (``timing.clock_offsets``) and the setup alone: CPU seconds of this tree against another, side by side.

For each tree (``--base TREE``, e.g. ``git worktree add /tmp/base main``, and
this one), a child process calibrates the cached simulated archive with
that tree's package, then times its clock stage ``--repeats`` times on the
final alignment (process CPU seconds, all threads: user + system) and
splits it into the along-track sums (``track_moments``) and the fit
(``timing_fit.fit``), with the stage's wall time (the sums' pass and the fit
overlap other work on the second core: wall is what a run waits for).  It prints the best of each, the ratio, and the
largest differences of the two trees' clock offsets and sigmas.  Where a
tree's sums place the kept plots from the alignment's placement state
(``align_plots.map_placed``), every repeat does, as the run's one call does.
Before calibrating, each child times the run's setup as a run does it
(``StorePlots.setup``: ``align.form_groups``, while its prefetch thread
imports scipy.special, then ``joint.setup``) and the groups' statement again,
warm: wall and CPU seconds.
Usage: python benchmarks/bench_clock.py --base TREE [--hours 6] [--repeats 3] [--rounds 2]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def child(tree: str, db: str, repeats: int) -> None:
    """Calibrate ``db`` with ``tree``'s package and time its clock stage; print JSON."""
    sys.path.insert(0, tree)
    import numpy as np
    from pipeline import run as run_mod
    from pipeline.estimate import timing, timing_fit
    from pipeline.settings import RunSettings
    from pipeline.store.db import connect
    from pipeline.estimate import align as align_mod, joint
    con = connect(db, read_only=True)
    s = RunSettings()
    network = run_mod.measured_network(con, s)
    run_mod.StorePlots(con).count_window(s)          # what a run reads first

    def wall_cpu(fn):
        c, w = time.process_time(), time.perf_counter()
        fn()
        return time.perf_counter() - w, time.process_time() - c
    setup = {"groups": wall_cpu(lambda: align_mod.form_groups(con, s)),
             "joint": wall_cpu(lambda: joint.setup(con, network, s)),
             "groups_warm": min(wall_cpu(lambda: align_mod.form_groups(con, s)) for _ in range(repeats))}
    out = run_mod.calibrate(con, network, s)
    inc, R = out.increment, len(out.network)
    spent = {"moments": 0.0, "fit": 0.0}

    def timed(name, fn):
        def wrapper(*a, **kw):
            c = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                spent[name] += time.process_time() - c
        return wrapper
    timing.track_moments = timed("moments", timing.track_moments)
    timing_fit.fit = timed("fit", timing_fit.fit)
    best = None
    for _ in range(repeats):
        spent.update(moments=0.0, fit=0.0)
        c, w = time.process_time(), time.perf_counter()
        t = timing.clock_offsets(con, out.network, out.biases, out.alignment, s, inc.estimable,
                                 fragment_range_offset_m=inc.fragment_range_offset_m,
                                 bias_cov=inc.cov[:R * inc.k, :R * inc.k])
        row = {"total": time.process_time() - c, "wall": time.perf_counter() - w, **spent}
        if best is None or row["total"] < best["total"]:
            best = row
    print(json.dumps({"package": run_mod.__file__, "cpu_s": best, "setup": setup, "groups": int(out.alignment.n_groups),
                      "clock_s": np.nan_to_num(t.offset_s).tolist(), "sigma_s": np.nan_to_num(t.sigma_s).tolist()}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=False)
    ap.add_argument("--hours", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2, help="children per tree, the trees alternating")
    ap.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(*args.child, args.repeats)
        return
    import numpy as np
    from _data import simulated_db
    db = str(simulated_db(args.hours))
    here = str(Path(__file__).resolve().parents[1])
    trees = ([("base", args.base)] if args.base else []) + [("this", here)]
    res = {}
    # The trees alternate, each child's best kept: a load that comes and goes
    # on a shared machine then weighs on both alike.
    for _ in range(max(args.rounds, 1)):
        for label, tree in trees:
            proc = subprocess.run([sys.executable, __file__, "--child", tree, db, "--repeats", str(args.repeats)],
                                  capture_output=True, text=True, check=True)
            r = json.loads(proc.stdout.splitlines()[-1])
            if label in res:           # each setup figure's best (by wall) over the rounds
                r["setup"] = {k: min(v, res[label]["setup"][k]) for k, v in r["setup"].items()}
            if label not in res or r["cpu_s"]["total"] < res[label]["cpu_s"]["total"]:
                res[label] = r
            else:
                res[label]["setup"] = r["setup"]
    print(f"clock stage, {args.hours:g} h archive, best of {args.rounds} x {args.repeats}, the trees alternating: "
          f"process CPU s (all threads)")
    print(f"{'tree':>5} {'groups':>7} {'total':>6} {'sums':>6} {'fit':>6} {'wall s':>6}  package")
    for label, r in res.items():
        c = r["cpu_s"]
        print(f"{label:>5} {r['groups']:>7} {c['total']:>6.2f} {c['moments']:>6.2f} {c['fit']:>6.2f} {c['wall']:>6.2f}  "
              f"{r['package']}")
    if "base" in res:
        b, t = res["base"], res["this"]
        ratio = {k: t["cpu_s"][k] / b["cpu_s"][k] for k in ("total", "moments", "fit", "wall")}
        print("this/base CPU: " + ", ".join(f"{k} {v:.2f}" for k, v in ratio.items()))
        dc = np.max(np.abs(np.subtract(b["clock_s"], t["clock_s"])))
        ds = np.max(np.abs(np.divide(t["sigma_s"], np.where(np.asarray(b["sigma_s"]) > 0, b["sigma_s"], 1.0)) - 1.0))
        print(f"largest |clock difference| {dc:.2e} s, largest relative sigma difference {ds:.2e}")
    names = ("groups", "joint", "groups_warm")
    print(f"setup, best of {args.rounds}: wall / CPU s")
    print(f"{'tree':>5} {'form_groups (first)':>20} {'joint.setup':>12} {'groups SQL warm':>16}")
    for label, r in res.items():
        cells = [f"{r['setup'][k][0]:.3f}/{r['setup'][k][1]:.3f}" for k in names]
        print(f"{label:>5} {cells[0]:>20} {cells[1]:>12} {cells[2]:>16}")
    if "base" in res:
        b, t = res["base"]["setup"], res["this"]["setup"]
        print("this/base: " + ", ".join(f"{k} wall {t[k][0] / b[k][0]:.2f} CPU {t[k][1] / b[k][1]:.2f}" for k in names))


if __name__ == "__main__":
    main()
