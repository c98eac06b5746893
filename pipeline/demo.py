"""The demo: the paper's case simulated, calibrated and compared with the truth."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.store import ingest
from pipeline import run as run_mod
from pipeline import sim as simulate
from pipeline.store.query import format_rows
from pipeline.settings import RunSettings
from pipeline.estimate import measurement


def compare_with_truth(output, truth: dict) -> tuple[list[str], list[tuple], dict]:
    """Estimated against simulated biases and clock offsets, per radar, plus RMS errors.

    Clock offsets are compared after removing the truth's mean over the radars
    the estimate averages to zero (radars alone fix only differences).
    """
    radars = {r["radar_id"]: r for r in truth["radars"]}
    net, b, inc, tm = output.network, output.biases, output.increment, output.timing
    ids = net.radar_ids
    true_dt = np.array([radars[r]["time_offset_s"] for r in ids])
    if tm.estimable.any():
        true_dt = true_dt - true_dt[tm.estimable].mean()
    rows, err_az, err_r, err_t = [], [], [], []
    for i, rid in enumerate(ids):
        t = radars[rid]
        ea = b.azimuth_deg[i] - t["azimuth_bias_deg"] if inc.estimable[i] else float("nan")
        er = b.range_m[i] - t["range_bias_m"] if inc.estimable[i] else float("nan")
        et = tm.offset_s[i] - true_dt[i] if tm.estimable[i] else float("nan")
        if inc.estimable[i]:
            err_az.append(ea)
            err_r.append(er)
        if tm.estimable[i]:
            err_t.append(et)
        rows.append((rid, t["azimuth_bias_deg"], b.azimuth_deg[i] if inc.estimable[i] else None, ea,
                     inc.sigma(i, 0), t["range_bias_m"], b.range_m[i] if inc.estimable[i] else None, er,
                     inc.sigma(i, 1), true_dt[i], tm.offset_s[i] if tm.estimable[i] else None, et))
    cols = ["radar_id", "true_az_deg", "est_az_deg", "err_az_deg", "sigma_az_deg", "true_range_m",
            "est_range_m", "err_range_m", "sigma_range_m", "true_dt_s", "est_dt_s", "err_dt_s"]
    rms = {"azimuth_deg": float(np.sqrt(np.mean(np.square(err_az)))) if err_az else float("nan"),
           "range_m": float(np.sqrt(np.mean(np.square(err_r)))) if err_r else float("nan"),
           "time_offset_s": float(np.sqrt(np.mean(np.square(err_t)))) if err_t else float("nan")}
    rows = [tuple(round(v, 6) if isinstance(v, float) else v for v in r) for r in rows]
    return cols, rows, rms


def run_demo(outdir: Path, *, seed: int = 1, log: Callable[[str], None] = print) -> str:
    """Simulate the default hour, ingest it, run, write report.html; return the comparison."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    db = outdir / "radalign.duckdb"
    if db.exists():
        db.unlink()
    log(f"simulating 12 radars, one hour (seed {seed}) into {outdir}")
    simulate.simulate(outdir / "sim", seed=seed)
    summary = ingest.ingest(db, [str(outdir / "sim" / "plots.parquet")], outdir / "sim" / "sites.csv")
    log(f"ingested {summary.rows_stored} plots ({summary.rows_rejected} rejected)")
    truth = json.loads((outdir / "sim" / "truth.json").read_text())
    # The paper's world has straight rays: the run is told so (known refractivity 0).
    result = run_mod.run(db, measurement.known_from_truth(truth, RunSettings()), log=log)
    cols, rows, rms = compare_with_truth(result.output, truth)
    text = format_rows(cols, rows)
    text += (f"RMS error over estimable radars: azimuth {rms['azimuth_deg']:.5f} deg, "
             f"range {rms['range_m']:.2f} m, clock offset {rms['time_offset_s'] * 1000:.1f} ms\n")
    try:
        from pipeline import report
        path = report.write_report(db, outdir / "report.html", result.run_id)
        text += f"report: {path}\n"
    except ImportError:
        pass
    text += f"database: {db}  (try: .venv/bin/radalign sql --db {db} 'SELECT * FROM latest_radar_bias')\n"
    return text
