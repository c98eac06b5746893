"""--reference adsb: anchors from plots matched to ADS-B recover injected biases and absolute
clock offsets; the run records its reference, absolute offsets and residuals against ADS-B."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import cli, query
from pipeline import calibration, run as run_mod
from pipeline import sim as simulate
from pipeline.estimate import adsb_heights, reference
from pipeline.errors import InputError
from pipeline.settings import RunSettings
from pipeline.store import adsb as adsb_store
from pipeline.store import ingest
from pipeline.store.db import connect

SIM = dict(seed=3, n_radars=6, hours=0.2, realistic=True, atmosphere=simulate.atmosphere_of(True))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ref")
    simulate.simulate(folder / "sim", adsb_fraction=0.75, **SIM)
    db = folder / "s.duckdb"
    ingest.ingest(db, [str(folder / "sim" / "plots.parquet")], folder / "sim" / "sites.csv")
    adsb_store.ingest_adsb(db, [str(folder / "sim" / "adsb.parquet")])
    truth = json.loads((folder / "sim" / "truth.json").read_text())
    return folder, db, truth


def test_anchors_recover_biases_and_absolute_clock_offsets(world):
    _, db, truth = world
    settings = RunSettings(reference="adsb")
    con = connect(db, read_only=True)
    try:
        net = calibration.measured_network(con, settings)
        anchors, matches = reference.adsb_anchors(con, net, settings)
    finally:
        con.close()
    tr = {r["radar_id"]: r for r in truth["radars"]}
    assert anchors.source == "adsb" and len(anchors.bias) == len(anchors.clock) == 6
    assert len(matches) > 20_000
    offsets = np.array([tr[rid]["time_offset_s"] for rid in net.radar_ids])
    assert np.ptp(offsets) > 2.0            # clocks 2.6 s apart: an error below 0.1 s is absolute
    z = []
    for b, c in zip(anchors.bias, anchors.clock):
        t = tr[net.radar_ids[b.radar]]
        err = np.array([b.mean[0] - t["azimuth_bias_deg"], b.mean[1] - t["range_bias_m"],
                        c.offset_s - t["time_offset_s"]])
        sd = np.array([np.sqrt(b.cov[0, 0]), np.sqrt(b.cov[1, 1]), c.sigma_s])
        assert abs(err[0]) < 0.004 and abs(err[1]) < 8.0 and abs(err[2]) < 0.08, (b.radar, err)
        assert np.all(sd < [0.003, 8.0, 0.06]) and np.all(sd > [1e-5, 0.1, 1e-3])
        z += list(err / sd)
    assert np.sqrt(np.mean(np.square(z))) < 2.0      # the sigmas are honest


def test_height_model_calibrated_by_aircraft_with_both_heights(world):
    _, db, truth = world
    atm = truth["effects"]["atmosphere"]
    # the geoid offset is a setting (it cannot be told from QNH by heights alone)
    settings = RunSettings(reference="adsb", geoid_offset_m=atm["geoid_offset_m"])
    con = connect(db, read_only=True)
    try:
        net = calibration.measured_network(con, settings)
        calibrated, anchor = adsb_heights.calibrated_network(con, net, settings)
        mid_h = (con.execute("SELECT (epoch_us(max(time)) + epoch_us(min(time))) * 0.5e-6 FROM adsb_reports")
                 .fetchall()[0][0] - simulate.ScenarioConfig().start_time.timestamp()) / 3600.0
    finally:
        con.close()
    assert anchor is not None and anchor.names[:2] == ["qnh_hpa", "isa_deviation_k"]
    # the truth at the fit's reference time (middle of the window) and point (the sites' centre, near the zone's)
    want_qnh = atm["qnh_hpa"] + atm["qnh_rate_hpa_per_h"] * mid_h
    want_dt = atm["isa_deviation_k"] + atm["isa_deviation_rate_k_per_h"] * mid_h
    assert calibrated.height_model.qnh_hpa == pytest.approx(want_qnh, abs=1.0)
    assert calibrated.height_model.isa_deviation_k == pytest.approx(want_dt, abs=1.5)
    assert np.sqrt(anchor.cov[0, 0]) < 1.0


def test_run_reference_adsb_writes_absolute_offsets_and_residuals(world):
    folder, db, truth = world
    run_id = run_mod.run(db, RunSettings(reference="adsb")).run_id
    assert query(db, "SELECT reference, status FROM runs WHERE run_id = ?", [run_id]) == [("adsb", "success")]
    assert query(db, "SELECT max(version) FROM schema_version")[0][0] >= 6       # reference columns
    rows = query(db, "SELECT radar_id, time_offset_s, time_offset_sigma_s, time_reference FROM radar_time_offset "
                     "WHERE run_id = ? ORDER BY radar_id", [run_id])
    tr = {r["radar_id"]: r["time_offset_s"] for r in truth["radars"]}
    assert {r[3] for r in rows} == {"adsb"} and len(rows) == 6
    for rid, off, sd, _ in rows:
        assert abs(off - tr[rid]) < 0.08 and sd < 0.06, (rid, off, tr[rid])
    resid = query(db, "SELECT radar_id, n_plots, n_aircraft, range_rms_before_m, range_rms_after_m, "
                      "azimuth_rms_before_deg, azimuth_rms_after_deg, along_track_rms_before_m, "
                      "along_track_rms_after_m FROM adsb_residual WHERE run_id = ? ORDER BY radar_id", [run_id])
    assert len(resid) == 6
    by = {r[0]: r for r in resid}
    # R03: 1000 m of range bias, R05: 5 deg of azimuth bias, R04: a 1.45 s clock, before correction
    assert by["R03"][3] > 900 and by["R03"][4] < 80
    assert by["R05"][5] > 4.9 and by["R05"][6] < 0.2
    assert by["R04"][7] > 150 and by["R04"][8] < by["R04"][7] / 2
    assert all(r[1] > 1000 and r[2] >= 5 for r in resid)
    # the report's ADS-B section shows the table per radar
    from types import SimpleNamespace
    from pipeline.report import adsb as report_adsb
    from pipeline.report.data import rows as report_rows
    con = connect(db, read_only=True)
    try:
        shown = report_rows(con, "adsb_residuals", run_id=run_id)
    finally:
        con.close()
    html = report_adsb.section_adsb(SimpleNamespace(adsb_residuals=shown, settings={"adsb_min_nacp": 8}))
    assert [r["radar_id"] for r in shown] == [f"R0{i}" for i in range(1, 7)]
    assert html.count("<tr>") == 7 and "(absolute)" in html and ">R03<" in html


def test_reference_adsb_without_adsb_reports_is_an_input_error(world, tmp_path):
    import shutil
    import duckdb
    db = tmp_path / "no_adsb.duckdb"
    shutil.copy(world[1], db)
    con = duckdb.connect(str(db))
    con.execute("DELETE FROM adsb_reports")
    con.close()
    with pytest.raises(InputError, match="--reference adsb: no plot in the window has ADS-B reports"):
        run_mod.run(db, RunSettings(reference="adsb"))     # InputError: exit 2 from the CLI
    last = query(db, "SELECT reference, status FROM runs ORDER BY run_id DESC LIMIT 1")
    assert last == [("adsb", "failed")]
    # the command line's --reference reaches the setting (and is checked there)
    res = cli("run", "--db", db, "--reference", "gnss")
    assert res.returncode == 2 and "reference 'gnss': expected one of network, adsb" in res.stderr


def test_reference_settings_are_checked():
    s = RunSettings.from_dict({"reference": "adsb", "adsb_min_nacp": 9, "adsb_max_gap_s": 5},
                              source="workflow.toml: [settings]")
    assert (s.reference, s.adsb_min_nacp, s.adsb_max_gap_s) == ("adsb", 9, 5.0)
    assert RunSettings().reference == "network"
    for bad in ({"reference": "gps"}, {"adsb_min_nacp": 12}, {"adsb_max_gap_s": 0},
                {"adsb_latency_sigma_s": -1.0}):
        with pytest.raises(InputError):
            RunSettings.from_dict(bad)


def test_anchors_merged_keeps_both_in_order_and_changes_neither():
    from pipeline.estimate.anchors import Anchors, BiasAnchor, ClockAnchor, HeightAnchor
    adsb = Anchors([BiasAnchor(0, np.zeros(2), np.eye(2))], [ClockAnchor(1, 0.25, 0.01)],
                   [HeightAnchor(["qnh_hpa"], np.array([1013.0]), np.eye(1))], source="adsb")
    extra = Anchors([BiasAnchor(2, np.ones(2), np.eye(2))], [ClockAnchor(3, -0.5, 0.02)], [])
    both = adsb.merged(extra)
    assert [a.radar for a in both.bias] == [0, 2] and [a.radar for a in both.clock] == [1, 3]
    assert [a.names for a in both.height] == [["qnh_hpa"]] and both.source == "adsb"
    assert len(adsb.bias) == 1 and len(adsb.clock) == 1 and len(extra.bias) == 1
    alone = adsb.merged(None)
    assert alone is not adsb and [a.radar for a in alone.clock] == [1] and alone.source == "adsb"
    alone.clock.append(ClockAnchor(4, 0.0, 1.0))
    assert len(adsb.clock) == 1
