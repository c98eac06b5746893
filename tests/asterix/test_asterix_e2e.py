"""End to end: a simulated scenario written as CAT048 recordings, ingested and
run, recovers the biases and clock offsets as well as the Parquet path does.

The scenario is the default simulated hour (12 radars, seed 1), the case the
issue's bounds are stated for (see test_solve.py).  It is written once as
Parquet and once as ASTERIX CAT048 recordings: four radars together in one
pcap capture (as a capture of a multicast group would hold them), four in a
pcap each, four as raw data blocks each (which carry no date: ingested with
``date``).  Each is ingested into its own store and run with the default
settings; the estimates are compared with the truth.
"""

from __future__ import annotations

import datetime as dt
import sys
from pathlib import Path
from types import SimpleNamespace

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # asterix_fixtures

from asterix_fixtures import encode_blocks, write_cat048  # noqa: E402

from pipeline.store import ingest
from pipeline import run
from pipeline.demo import compare_with_truth  # noqa: E402
from pipeline.settings import RunSettings  # noqa: E402
from pipeline.sim import ScenarioConfig, simulate_scenario  # noqa: E402

# The bounds on the default simulated hour (RMS over radars).
AZ_BOUND_DEG = 0.001
RANGE_BOUND_M = 3.0
TIME_BOUND_S = 0.010

# ASTERIX resolutions: I048/040 RHO 1/256 NM (7.23 m), THETA 360/2^16 deg
# (0.0055 deg), I048/140 time of day 1/128 s (7.8 ms).  Altitude is sent as
# a flight level in 25 ft steps: the simulator already reports altitude_m
# rounded to 25 ft, so the encoder's rounding loses nothing.
RHO_STEP_M = 1852.0 / 256
THETA_STEP_DEG = 360.0 / 65536
TOD_STEP_S = 1.0 / 128


@pytest.fixture(scope="module")
def scenario():
    return simulate_scenario(ScenarioConfig(seed=1, hours=1.0, n_radars=12))


def _write_recordings(scenario, folder: Path) -> tuple[list[str], dict[dt.date, list[str]]]:
    """The plots as CAT048 recordings: (pcap paths, {start date: raw paths}).

    Encoded with the fixtures' numpy encoder: libasterix builds about 4,000
    records/s, some 100 s for this hour's 420,000 plots;
    test_numpy_encoder_matches_libasterix checks the bytes are the same.
    """
    plots, sites = scenario.plots, scenario.sites
    ids = sorted(set(sites.column("radar_id").to_pylist()))

    def of(radars):
        return plots.filter(pc.is_in(plots.column("radar_id"), pa.array(radars, pa.string())))

    pcaps = [str(write_cat048(folder / "network.pcap", of(ids[:4]), sites, "pcap", encoder="numpy"))]
    for rid in ids[4:8]:
        pcaps.append(str(write_cat048(folder / f"{rid}.pcap", of([rid]), sites, "pcap", encoder="numpy")))
    raw: dict[dt.date, list[str]] = {}
    for rid in ids[8:]:
        sub = of([rid])
        # A raw recording's date is the UTC date it starts on.  The scenario
        # starts at 00:00 UTC and clock offsets reach +-1.5 s, so a radar
        # whose clock is behind starts its recording on the previous day.
        start = pc.min(sub.column("time")).as_py().astimezone(dt.timezone.utc).date()
        path = write_cat048(folder / f"{rid}.ast", sub, sites, "raw", encoder="numpy")
        raw.setdefault(start, []).append(str(path))
    return pcaps, raw


@pytest.fixture(scope="module")
def runs(scenario, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("asterix_e2e")
    sites_csv = tmp / "sites.csv"
    pacsv.write_csv(scenario.sites, sites_csv)

    parquet = tmp / "plots.parquet"
    pq.write_table(scenario.plots, parquet)
    db_pq = tmp / "parquet.duckdb"
    ingest.ingest(db_pq, [str(parquet)], sites_csv)
    # The simulated world has straight rays: the run is told so (known refractivity 0).
    run_pq = run.run(db_pq, RunSettings(refractivity_n0=0.0))

    pcaps, raw = _write_recordings(scenario, tmp)
    db_ast = tmp / "asterix.duckdb"
    # captures are dated by their packet time stamps; raw files need the date
    summaries = [ingest.ingest(db_ast, pcaps, sites_csv)]
    for date, paths in sorted(raw.items()):
        summaries.append(ingest.ingest(db_ast, paths, None, date=date))
    run_ast = run.run(db_ast, RunSettings(refractivity_n0=0.0))
    return SimpleNamespace(db_pq=db_pq, db_ast=db_ast, run_pq=run_pq, run_ast=run_ast, summaries=summaries,
                           raw_dates=sorted(raw))


def _stored_plots(db: Path) -> dict[str, np.ndarray]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        t = con.sql(
            "SELECT radar_id, aircraft_id, epoch_us(time) AS t_us, range_m, azimuth_deg, altitude_m, "
            "pressure_altitude_ft "
            "FROM plots ORDER BY radar_id, aircraft_id, time"
        ).to_arrow_table()
    finally:
        con.close()
    return {name: t.column(name).to_numpy(zero_copy_only=False) for name in t.column_names}


def test_recordings_hold_the_plots_to_asterix_resolution(scenario, runs):
    """Every plot arrives, on the right day, rounded to the ASTERIX steps."""
    n = scenario.plots.num_rows
    files = [f for s in runs.summaries for f in s.files]
    assert len(files) == 9
    assert all(f.status == "loaded" and f.rows_rejected == 0 and not f.notes for f in files), files
    assert sum(f.rows_stored for f in files) == n
    # midnight is crossed in raw files too: two (R09, R12, clocks behind)
    # start the day before the scenario, two on its day
    day = scenario.config.start_time.date()
    assert runs.raw_dates == [day - dt.timedelta(days=1), day]

    a, p = _stored_plots(runs.db_ast), _stored_plots(runs.db_pq)
    assert len(a["t_us"]) == len(p["t_us"]) == n
    # sorted alike: two plots of one aircraft by one radar are a scan (>= 4 s) apart
    assert (a["radar_id"] == p["radar_id"]).all() and (a["aircraft_id"] == p["aircraft_id"]).all()
    assert np.abs(a["t_us"] - p["t_us"]).max() <= TOD_STEP_S / 2 * 1e6 + 1
    assert np.abs(a["range_m"] - p["range_m"]).max() <= RHO_STEP_M / 2 + 1e-6
    daz = (a["azimuth_deg"] - p["azimuth_deg"] + 180.0) % 360.0 - 180.0
    assert np.abs(daz).max() <= THETA_STEP_DEG / 2 + 1e-9
    # I048/090 is a flight level, i.e. a pressure altitude: the reader stores
    # it as pressure_altitude_ft and no altitude_m (the run places it with the
    # height model).  The encoder writes the simulated height as the flight
    # level (both on the 25 ft grid), so it comes back as that many feet.
    assert np.isnan(a["altitude_m"].astype(float)).all()
    assert np.abs(a["pressure_altitude_ft"] * 0.3048 - p["altitude_m"]).max() < 1e-6


def test_biases_and_offsets_recovered_as_well_as_from_parquet(scenario, runs):
    _, _, rms_pq = compare_with_truth(runs.run_pq.output, scenario.truth)
    _, _, rms_ast = compare_with_truth(runs.run_ast.output, scenario.truth)
    # Measured (seed 1, one hour, 12 radars; RMS over radars):
    #   Parquet  azimuth 0.00074 deg, range 1.11 m, clock offset 3.35 ms
    #   ASTERIX  azimuth 0.00073 deg, range 1.18 m, clock offset 3.44 ms
    # The ASTERIX path sees every plot rounded to the steps above.  Rounding
    # adds, per plot, noise of step / sqrt(12) (2.1 m, 0.0016 deg, 2.3 ms)
    # to simulated noise of 30-70 m and 0.05-0.1 deg, so it barely changes
    # the estimates' precision; it does change which fragments pass the
    # gates, which moves the estimates by a fraction of their own error
    # (on a half-hour scenario the same comparison moved them by up to 5 %).
    # Tolerance: 1.5 x the Parquet path's error, plus a tenth of the per-plot
    # rounding noise in case the Parquet error happens to be near zero; and
    # the bounds, which must hold for ASTERIX input too.
    allowance = {
        "azimuth_deg": THETA_STEP_DEG / np.sqrt(12) / 10,
        "range_m": RHO_STEP_M / np.sqrt(12) / 10,
        "time_offset_s": TOD_STEP_S / np.sqrt(12) / 10,
    }
    bounds = {"azimuth_deg": AZ_BOUND_DEG, "range_m": RANGE_BOUND_M, "time_offset_s": TIME_BOUND_S}
    for key, bound in bounds.items():
        assert rms_pq[key] <= bound, ("parquet", rms_pq)  # the reference itself meets the bounds
        assert rms_ast[key] <= 1.5 * rms_pq[key] + allowance[key], (key, rms_ast, rms_pq)
        assert rms_ast[key] <= bound, (key, rms_ast)
    assert runs.run_ast.output.converged


def test_numpy_encoder_matches_libasterix(scenario):
    """The encoder the end-to-end test uses writes libasterix's bytes."""
    plots, sites = scenario.plots, scenario.sites
    sample = plots.take(np.linspace(0, plots.num_rows - 1, 400).astype(np.int64))
    for opts in ({}, {"mode_3a": True}, {"max_records": 3, "block_seconds": 30.0}):
        assert encode_blocks(sample, sites, encoder="numpy", **opts) == encode_blocks(sample, sites, **opts), opts
