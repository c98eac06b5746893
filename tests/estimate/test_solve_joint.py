"""The joint solve: global measurement-model parameters, per-aircraft range offsets, anchors,
standard errors clustered by aircraft.  Small seeded simulations of pipeline.sim."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import calibration
from pipeline import sim
from pipeline.demo import compare_with_truth
from pipeline.estimate.anchors import Anchors, BiasAnchor
from pipeline.estimate.heights import HeightModel
from pipeline.settings import RunSettings
from pipeline.store import ingest
from pipeline.store.db import connect


def _store(folder, **world):
    sim.simulate(folder, seed=3, n_radars=6, hours=0.25, **world)
    db = folder / "s.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    return db, json.loads((folder / "truth.json").read_text())


def _calibrate(db, settings, anchors=None):
    con = connect(db, read_only=True)
    try:
        return calibration.calibrate(con, calibration.measured_network(con, settings), settings, anchors=anchors)
    finally:
        con.close()


@pytest.fixture(scope="module")
def transponder_world(tmp_path_factory):
    """The world with transponder delays (sigma 25 m), run with the offsets modelled and not."""
    db, truth = _store(tmp_path_factory.mktemp("transponder"), transponder_delay_sigma_m=25.0)
    return (truth, _calibrate(db, RunSettings(refractivity_n0=0.0)),
            _calibrate(db, RunSettings(refractivity_n0=0.0, transponder_sigma_m=0.0)))


@pytest.fixture(scope="module")
def nominal_world(tmp_path_factory):
    return _store(tmp_path_factory.mktemp("nominal"))


def test_height_model_and_refractivity_recovered_with_the_biases(tmp_path):
    """Pressure-only plots on a warm high-pressure day, refraction N0 315; the run starts from the
    standard atmosphere and N0 290.  The heights the estimated model gives to the pressure levels
    the traffic flies come back to within tens of metres of the truth (they were hundreds of metres
    off; QNH and dT are nearly interchangeable over these levels, so the one the fragments
    determine best absorbs the other), N0 within 3 sigma, and the biases within their errors."""
    truth_atm = {"qnh_hpa": 1023.25, "isa_deviation_k": 10.0}
    sim.simulate(tmp_path, seed=2, n_radars=6, hours=0.25, pressure_altitude=True, atmosphere=truth_atm,
                 refraction_n0=315.0)
    db = tmp_path / "s.duckdb"
    ingest.ingest(db, [str(tmp_path / "plots.parquet")], tmp_path / "sites.csv")
    truth = json.loads((tmp_path / "truth.json").read_text())
    # A uniform world: the gradients and rates have no prior (estimated only where determined, here not).
    settings = RunSettings(refractivity_n0=290.0, transponder_sigma_m=0.0, max_sigma_refractivity_n0=50.0,
                           **{f: 0.0 for f in RunSettings.__dataclass_fields__
                              if "_prior_sigma_" in f and ("gradient" in f or "rate" in f)})
    out = _calibrate(db, settings)
    inc = out.increment
    assert "refractivity_n0" in inc.global_names and "isa_deviation_k" in inc.global_names
    n0, s_n0 = out.network.refraction.n0, inc.global_sigma("refractivity_n0")
    assert abs(n0 - 315.0) < 3.0 * s_n0 and s_n0 < 50.0, (n0, s_n0)
    ft = np.array([25000.0, 30000.0, 35000.0])
    true_h = HeightModel(**truth_atm).height_m(ft)
    start_err = np.abs(HeightModel().height_m(ft) - true_h)
    err = np.abs(out.network.height_model.height_m(ft) - true_h)
    assert start_err.min() > 300.0
    # Measured: 56-65 m left of 336-437 m in this six-radar quarter hour.
    assert err.max() < 0.25 * start_err.min(), (err, start_err)
    _, rows, rms = compare_with_truth(out, truth)
    # Range within its standard errors (9 m RMS here: the small world determines N0 and dT weakly).
    z = np.array([r[7] / r[8] for r in rows])
    assert np.sqrt(np.mean(z * z)) < 2.0 and rms["azimuth_deg"] < 0.003, (rms, z)


def test_transponder_offsets_do_not_bias_the_range(transponder_world):
    """Per-aircraft offsets (sigma 25 m) modelled: the range biases are better than unmodelled
    (7.2 against 10.5 m in this small world), with honest standard errors, and the estimated
    offsets follow the simulated ones."""
    truth, out, unmodelled = transponder_world
    _, rows, rms = compare_with_truth(out, truth)
    _, _, rms_0 = compare_with_truth(unmodelled, truth)
    assert rms["range_m"] < 0.85 * rms_0["range_m"], (rms, rms_0)
    z = np.array([r[7] / r[8] for r in rows])
    assert np.sqrt(np.mean(z * z)) < 2.0, z
    inc = out.increment
    true_off = truth["effects"]["transponder"]["range_offset_m"]
    est = np.array([o for a, o in zip(inc.aircraft_ids, inc.aircraft_offset_m) if a in true_off])
    tru = np.array([true_off[a] for a in inc.aircraft_ids if a in true_off])
    assert len(est) > 20
    assert np.corrcoef(est, tru)[0, 1] > 0.4        # measured 0.50 (a quarter hour of 6 radars)
    # Shrunk towards the zero-mean prior, never beyond the truth on the whole.
    assert np.std(est) <= np.std(tru) * 1.1
    # Every fragment of an aircraft carries its offset, for the clock stage.
    ids = list(inc.aircraft_ids)
    f = next(i for i, a in enumerate(out.alignment.f_aircraft) if a in ids)
    assert inc.fragment_range_offset_m[f] == inc.aircraft_offset_m[ids.index(out.alignment.f_aircraft[f])]


def test_clustered_standard_errors_exceed_independent_ones_with_aircraft_effects(transponder_world):
    """Transponder offsets not modelled: the fragments of one aircraft share an error, and the
    standard errors clustered by aircraft are larger than those that treat fragments as independent."""
    inc = transponder_world[2].increment
    R, k = len(inc.estimable), inc.k
    clustered = np.sqrt(np.diag(inc.cov)).reshape(R, k)[inc.estimable]
    independent = np.sqrt(np.diag(inc.cov_model)).reshape(R, k)[inc.estimable]
    assert np.all(np.isfinite(clustered)) and np.all(np.isfinite(independent))
    assert np.mean(clustered[:, 1] / independent[:, 1]) > 1.2


def test_an_anchor_fixes_its_radar_and_the_rest_follow(nominal_world):
    """A bias anchor with a tiny covariance holds radar 0 at the anchor's value (known values:
    the truth plus 0.01 deg and 30 m); the other radars, tied to it by the fragments, move with it."""
    db, truth = nominal_world
    settings = RunSettings(refractivity_n0=0.0, transponder_sigma_m=0.0)
    free = _calibrate(db, settings)
    t0 = next(r for r in truth["radars"] if r["radar_id"] == free.network.radar_ids[0])
    mean = np.array([t0["azimuth_bias_deg"] + 0.01, t0["range_bias_m"] + 30.0])
    anchors = Anchors(bias=[BiasAnchor(0, mean, np.diag([1e-12, 1e-8]))], source="test")
    held = _calibrate(db, settings, anchors=lambda con, net, s: anchors)
    b = held.biases
    assert abs(b.azimuth_deg[0] - mean[0]) < 1e-5 and abs(b.range_m[0] - mean[1]) < 1e-2
    assert held.increment.sigma(0, 1) < 0.01
    others = held.increment.estimable.copy()
    others[0] = False
    d_az = (b.azimuth_deg - free.biases.azimuth_deg)[others]
    d_r = (b.range_m - free.biases.range_m)[others]
    # The others' biases move to stay consistent with radar 0's displaced ones.
    assert np.max(np.abs(d_r)) > 1.0 and np.max(np.abs(d_az)) > 1e-4, (d_az, d_r)
    assert held.increment.residual_rms_m > free.increment.residual_rms_m


def test_anchored_radar_is_not_ruled_out_for_few_fragments(nominal_world):
    """With min_fragments_per_radar above every radar's count, only the anchored radar stays."""
    db, truth = nominal_world
    settings = RunSettings(refractivity_n0=0.0, transponder_sigma_m=0.0, min_fragments_per_radar=100000)
    t0 = truth["radars"][0]
    anchors = Anchors(bias=[BiasAnchor(0, np.array([t0["azimuth_bias_deg"], t0["range_bias_m"]]),
                                       np.diag([1e-6, 1.0]))])
    con = connect(db, read_only=True)
    try:
        network = calibration.measured_network(con, settings)
        from pipeline.estimate import align as align_mod
        from pipeline.estimate import solve
        from pipeline.estimate.model import Biases
        align_mod.form_groups(con, settings)
        al = align_mod.align(con, network, Biases.zeros(len(network)), settings)
        inc = solve.solve_increment(network, Biases.zeros(len(network)), al, settings, anchors=anchors)
    finally:
        con.close()
    assert inc.estimable[0] and not inc.estimable[1:].any()
    assert abs(inc.delta.range_m[0] - t0["range_bias_m"]) < 3.0


def test_height_columns_of_the_solve_match_the_reference_columns(nominal_world):
    """The solve's QNH and dT columns (finite differences of its exact model) against
    pipeline.estimate.height_terms (independent: height derivative x cross-track per metre),
    with every group taken as placed from its pressure altitude."""
    from pipeline.estimate import align as align_mod
    from pipeline.estimate import height_terms
    from pipeline.estimate.joint import JointSetup
    from pipeline.estimate.model import Biases
    from pipeline.estimate.solve_base import Problem, model
    db, _ = nominal_world
    settings = RunSettings(refractivity_n0=0.0)
    con = connect(db, read_only=True)
    try:
        network = calibration.measured_network(con, settings)
        align_mod.form_groups(con, settings)
        al = align_mod.align(con, network, Biases.zeros(len(network)), settings)
    finally:
        con.close()
    sel = np.flatnonzero(al.g_used)
    ft = network.height_model.pressure_altitude_ft(al.g_polar[:, 2])
    joint = JointSetup(pressure_share=np.ones(al.n_groups), pressure_ft=ft)
    names = ["qnh_hpa", "isa_deviation_k"]
    R = len(network)
    problem = Problem(network, Biases.zeros(R), al, sel, 2, settings, np.ones(2 * R + 2, bool), joint, names)
    ridx, e_fun, _, jacg_fun = model(problem)
    z = np.zeros(len(sel))
    e0 = e_fun(z, z, z, np.zeros(2))
    cols = jacg_fun(z, z, z, e0, np.zeros(2))
    ref = height_terms.height_columns(network, network.height_model, names, ridx, al.g_polar[sel],
                                      al.normal_ecef()[al.g_fid[sel]], ft[sel])
    scale = np.abs(ref).max(axis=0)
    assert scale.min() > 0.1                   # metres of cross-track per hPa / K: the data see them
    assert np.max(np.abs(cols - ref) / scale) < 0.02
