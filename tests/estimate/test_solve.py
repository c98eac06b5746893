"""Solver end to end: recovery of injected biases and clock offsets from simulated data."""
from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from conftest import ingest_tables
from pipeline import run as run_mod
from pipeline import sim as simulate
from pipeline.store import db as store
from pipeline.demo import compare_with_truth
from pipeline.settings import RunSettings

# The simulated worlds here have straight rays: the run is told so (known refractivity 0).

# The bounds on the default simulated hour (RMS over radars).
AZ_BOUND_DEG = 0.001
RANGE_BOUND_M = 3.0
TIME_BOUND_S = 0.010


def calibrate(tmp_path, name, plots, sites, settings=None):
    db = tmp_path / f"{name}.duckdb"
    ingest_tables(db, plots, sites, tmp_path / name)
    res = run_mod.run(db, settings or RunSettings(refractivity_n0=0.0))
    return db, res


@pytest.fixture(scope="module")
def paper_case():
    return simulate.simulate_scenario(simulate.ScenarioConfig(seed=1))


@pytest.fixture(scope="module")
def paper_run(paper_case, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("paper")
    db, res = calibrate(tmp, "polar", paper_case.plots, paper_case.sites)
    return db, res


def test_default_case_recovers_biases_and_offsets(paper_case, paper_run):
    db, res = paper_run
    cols, rows, rms = compare_with_truth(res.output, paper_case.truth)
    assert rms["azimuth_deg"] <= AZ_BOUND_DEG, rms
    assert rms["range_m"] <= RANGE_BOUND_M, rms
    assert rms["time_offset_s"] <= TIME_BOUND_S, rms
    truth = {r["radar_id"]: r for r in paper_case.truth["radars"]}
    by_id = {r[0]: dict(zip(cols, r)) for r in rows}
    five = [rid for rid, t in truth.items() if t["azimuth_bias_deg"] == 5.0]
    km = [rid for rid, t in truth.items() if t["range_bias_m"] == 1000.0]
    assert five and km
    assert abs(by_id[five[0]]["err_az_deg"]) < 3 * AZ_BOUND_DEG
    assert abs(by_id[km[0]]["err_range_m"]) < 3 * RANGE_BOUND_M
    # Converges in at most 4 iterations (the paper needed 3).
    assert len(res.output.iterations) <= 4 and res.output.converged


def test_results_stored_with_signs(paper_case, paper_run):
    db, res = paper_run
    con = store.connect(db, read_only=True)
    try:
        bias = con.sql("SELECT radar_id, azimuth_bias_deg, range_bias_m, estimable FROM latest_radar_bias "
                       "ORDER BY radar_id").fetchall()
        offs = con.sql("SELECT radar_id, time_offset_s FROM latest_radar_time_offset ORDER BY radar_id").fetchall()
        n_pairs = con.sql("SELECT count(*) FROM latest_pair_time_offset").fetchall()[0][0]
        its = con.sql("SELECT count(*) FROM run_iterations WHERE run_id = ?", params=[res.run_id]).fetchall()[0][0]
        frag = con.sql("SELECT count(*), count(*) FILTER (WHERE used) FROM latest_fragment").fetchall()[0]
        status = con.sql("SELECT status FROM runs WHERE run_id = ?", params=[res.run_id]).fetchall()[0][0]
    finally:
        con.close()
    truth = {r["radar_id"]: r for r in paper_case.truth["radars"]}
    assert len(bias) == 12 and all(b[3] for b in bias)
    # Contract sign: bias = measured - true, so the estimate has the truth's sign.
    for rid, az, rg, _ in bias:
        assert abs(az - truth[rid]["azimuth_bias_deg"]) < 0.005
        assert abs(rg - truth[rid]["range_bias_m"]) < 10
    assert abs(sum(o[1] for o in offs)) < 1e-9          # gauge: mean zero
    assert n_pairs >= 11 and its == len(res.output.iterations)
    assert frag[1] > 1000 and status == "success"


def test_geographic_form_only(paper_case, tmp_path):
    plots = paper_case.plots.drop_columns(["range_m", "azimuth_deg"])
    _, res = calibrate(tmp_path, "geo", plots, paper_case.sites)
    _, _, rms = compare_with_truth(res.output, paper_case.truth)
    assert rms["azimuth_deg"] <= AZ_BOUND_DEG, rms
    assert rms["range_m"] <= RANGE_BOUND_M, rms
    assert rms["time_offset_s"] <= TIME_BOUND_S, rms


def test_robust_to_outliers_and_misassociation(tmp_path):
    case = simulate.simulate_scenario(simulate.ScenarioConfig(seed=4, outlier_fraction=0.02,
                                                              misassociation_fraction=0.01))
    _, res = calibrate(tmp_path, "dirty", case.plots, case.sites)
    _, _, rms = compare_with_truth(res.output, case.truth)
    assert rms["azimuth_deg"] <= 2 * AZ_BOUND_DEG, rms
    assert rms["range_m"] <= 2 * RANGE_BOUND_M, rms
    assert rms["time_offset_s"] <= 2 * TIME_BOUND_S, rms


def test_paper_estimator_reproduces_paper_accuracy(paper_case, tmp_path):
    _, res = calibrate(tmp_path, "paper", paper_case.plots, paper_case.sites,
                       RunSettings(refractivity_n0=0.0, estimator="paper"))
    _, _, rms = compare_with_truth(res.output, paper_case.truth)
    # The paper reached 0.01 deg and 30 m with it.
    assert rms["azimuth_deg"] <= 0.01, rms
    assert rms["range_m"] <= 30.0, rms
    assert res.output.increment.estimable.all()


def test_radar_with_little_overlap_is_not_estimable(paper_case, tmp_path):
    plots = paper_case.plots
    victim = "R05"
    t0 = pc.min(plots.column("time")).as_py()
    import datetime as dt
    # The victim keeps the plots of three aircraft over its first five minutes: a few fragments.
    mine = plots.filter(pc.equal(plots.column("radar_id"), victim))
    few = pa.array(sorted(set(mine.column("aircraft_id").to_pylist()))[:3])
    early = pc.less(plots.column("time"), pa.scalar(t0 + dt.timedelta(minutes=5),
                                                    plots.schema.field("time").type))
    keep = pc.or_(pc.not_equal(plots.column("radar_id"), victim),
                  pc.and_(early, pc.is_in(plots.column("aircraft_id"), value_set=few)))
    _, res = calibrate(tmp_path, "sparse", plots.filter(keep), paper_case.sites)
    out = res.output
    i = out.network.radar_ids.index(victim)
    assert not out.increment.estimable[i]
    assert "too little overlap" in out.increment.reason[i]
    others = [j for j in range(12) if j != i]
    assert out.increment.estimable[others].all()
    db = tmp_path / "sparse.duckdb"
    con = store.connect(db, read_only=True)
    try:
        row = con.sql("SELECT azimuth_bias_deg, range_bias_m, estimable, reason FROM latest_radar_bias "
                      "WHERE radar_id = ?", params=[victim]).fetchall()[0]
    finally:
        con.close()
    assert row[0] is None and row[1] is None and row[2] is False and row[3]
    _, _, rms = compare_with_truth(out, paper_case.truth)
    assert rms["azimuth_deg"] <= 2 * AZ_BOUND_DEG and rms["range_m"] <= 2 * RANGE_BOUND_M


def test_time_reference_gauge(paper_case, paper_run, tmp_path):
    db, base = paper_run
    res = run_mod.run(db, RunSettings(refractivity_n0=0.0, time_reference="R03"))
    t = res.output.timing
    ids = res.output.network.radar_ids
    i = ids.index("R03")
    assert t.offset_s[i] == 0.0
    # Differences between radars do not depend on the gauge.
    d_ref = t.offset_s - t.offset_s[0]
    d_mean = base.output.timing.offset_s - base.output.timing.offset_s[0]
    assert np.allclose(d_ref, d_mean, atol=2e-3)
    truth = {r["radar_id"]: r["time_offset_s"] for r in paper_case.truth["radars"]}
    err = [t.offset_s[j] - (truth[r] - truth["R03"]) for j, r in enumerate(ids)]
    assert np.sqrt(np.mean(np.square(err))) < 2 * TIME_BOUND_S


def test_range_gain_recovered_when_estimated(tmp_path):
    """With the option on, a range gain (measured = true*(1+gain) + bias) comes out too."""
    gains = {0: 2e-4, 3: -1.5e-4, 7: 1e-4}          # 60 m, -45 m, 30 m at 300 km
    case = simulate.simulate_scenario(simulate.ScenarioConfig(
        seed=2, biases={i: {"range_gain": g} for i, g in gains.items()}))
    _, res = calibrate(tmp_path, "gain", case.plots, case.sites, RunSettings(refractivity_n0=0.0, estimate_range_gain=True))
    out = res.output
    assert out.increment.k == 3 and out.increment.estimable.all()
    truth = {r["radar_id"]: r for r in case.truth["radars"]}
    err_g, z = [], []
    for i, rid in enumerate(out.network.radar_ids):
        e = out.biases.range_gain[i] - truth[rid]["range_gain"]
        err_g.append(e)
        z.append(e / out.increment.sigma(i, 2))
    # Gain and range bias trade off along the radial: the gain is still found to
    # well under its size, and its standard error covers the error.
    assert np.sqrt(np.mean(np.square(err_g))) < 3e-5
    assert np.sqrt(np.mean(np.square(z))) < 2.0
    _, _, rms = compare_with_truth(out, case.truth)
    assert rms["azimuth_deg"] <= AZ_BOUND_DEG and rms["range_m"] <= 3 * RANGE_BOUND_M, rms


def test_radar_whose_geometry_is_too_poor_is_not_estimable(paper_case, paper_run, tmp_path):
    """A radar whose standard error exceeds the limit comes out not estimable; the rest are solved.

    The limit is set just under the worst radar's range sigma.  The verdict is
    made on the solve with every candidate radar: leaving one out weakens its
    neighbours a little, which is reported in their sigmas but does not peel
    them off one after another.
    """
    db, base = paper_run
    inc = base.output.increment
    sig = np.array([inc.sigma(i, 1) for i in range(12)])
    worst = int(np.argmax(sig))
    limit = float(0.99 * sig[worst])
    res = run_mod.run(db, RunSettings(refractivity_n0=0.0, max_sigma_range_m=limit))
    out = res.output
    est = out.increment.estimable
    assert not est[worst]
    assert "too little variety of geometry" in out.increment.reason[worst]
    assert est.sum() == 11
    assert not out.timing.estimable[worst]        # positions not corrected: no clock offset
    _, _, rms = compare_with_truth(out, paper_case.truth)
    assert rms["azimuth_deg"] <= 2 * AZ_BOUND_DEG and rms["range_m"] <= 2 * RANGE_BOUND_M, rms
    con = store.connect(db, read_only=True)
    try:
        row = con.sql("SELECT range_bias_m, estimable, reason FROM radar_bias WHERE run_id = ? AND radar_id = ?",
                      params=[res.run_id, out.network.radar_ids[worst]]).fetchall()[0]
    finally:
        con.close()
    assert row[0] is None and row[1] is False and row[2].startswith("too little variety of geometry")
