"""Writing a simulated scenario: ``plots.parquet``, ``sites.csv``, ``truth.json``.

Entry point: :func:`simulate` (config keywords in, files out); each file is
written to a temporary name and renamed, so a reader never sees half a file.
"""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pyarrow.parquet as pq

from pipeline.sim.config import SAC, ScenarioConfig
from pipeline.sim.scenario import Scenario


def _atomic(path: Path, write) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def write_scenario(scenario: Scenario, outdir: Path, adsb_fraction: float = 0.0) -> dict[str, Path]:
    """Write ``plots.parquet``, ``sites.csv`` and ``truth.json`` into ``outdir``,
    and ``adsb.parquet`` for ``adsb_fraction`` of the aircraft when it is > 0
    (:mod:`pipeline.sim.adsb`).

    Each chunk of plots is one Parquet row group; if the plots are not in memory
    they are generated and streamed chunk by chunk, in bounded memory.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)

    def write_plots(tmp: Path):
        with pq.ParquetWriter(tmp, scenario._schema()) as writer:
            if scenario._plots is not None:
                offset = 0
                for n in scenario._chunk_rows:
                    writer.write_table(scenario._plots.slice(offset, n))
                    offset += n
            else:
                for table in scenario.iter_plot_chunks():
                    writer.write_table(table)

    def write_sites(tmp: Path):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["radar_id", "lat_deg", "lon_deg", "height_m", "name", "sac", "sic"])
            for i, r in enumerate(scenario.radars):
                w.writerow([r.radar_id, repr(r.lat_deg), repr(r.lon_deg), repr(r.height_m),
                            f"Simulated radar {r.radar_id}", SAC, i + 1])

    paths = {"plots": _atomic(outdir / "plots.parquet", write_plots)}
    if scenario._plots is None:
        scenario._plots_path = paths["plots"]
    paths["sites"] = _atomic(outdir / "sites.csv", write_sites)
    if adsb_fraction > 0:
        from pipeline.sim.adsb import write_adsb
        paths["adsb"] = _atomic(outdir / "adsb.parquet", lambda tmp: write_adsb(scenario, adsb_fraction, tmp))
    paths["truth"] = _atomic(outdir / "truth.json", lambda tmp: tmp.write_text(
        json.dumps(scenario.truth, indent=2) + "\n"))
    return paths


def simulate(outdir, *, adsb_fraction: float = 0.0, **config_kwargs) -> Scenario:
    """Simulate with ``ScenarioConfig(**config_kwargs)`` and stream it to ``outdir``
    (with ``adsb.parquet`` for ``adsb_fraction`` of the aircraft when > 0)."""
    if not 0.0 <= adsb_fraction <= 1.0:
        raise ValueError(f"adsb_fraction must be in [0, 1], got {adsb_fraction}")
    scenario = Scenario(ScenarioConfig(**config_kwargs))
    write_scenario(scenario, Path(outdir), adsb_fraction)
    return scenario
