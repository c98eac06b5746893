"""Bias recovery in simulated real-world conditions, with the run's measurement model."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline import run as run_mod
from pipeline import sim
from pipeline.demo import compare_with_truth
from pipeline.settings import RunSettings
from pipeline.store import ingest
from tests.conftest import query

SMALL = dict(seed=1, n_radars=8, hours=0.5)     # nominal world: 1.4 m range RMS


@pytest.fixture(scope="module")
def refraction_world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("refraction")
    sim.simulate(folder, **SMALL, refraction_n0=315.0)
    db = folder / "db.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    return db, json.loads((folder / "truth.json").read_text())


def _range_figures(db, truth, settings):
    out = run_mod.run(db, settings).output
    _, rows, rms = compare_with_truth(out, truth)
    z = np.array([r[7] / r[8] for r in rows if r[7] is not None])
    return rms, float(np.sqrt(np.mean(z ** 2)))


def _height_model_rows(db):
    return {p: (v, s, src) for p, v, s, src in query(
        db, "SELECT parameter, value, sigma, source FROM latest_height_model")}


def test_refraction_with_known_n0_is_recovered_within_nominal_bounds(refraction_world):
    db, truth = refraction_world
    assert truth["effects"]["refraction"]["n0"] == 315.0
    rms, z_rms = _range_figures(db, truth, RunSettings(refractivity_n0=315.0, qnh_hpa=1020.0,
                                                       estimate_refractivity=False))
    assert rms["range_m"] < 3.0 and z_rms < 1.5
    assert rms["azimuth_deg"] < 0.003
    # The run records the measurement model it placed the plots with (known values: no sigma).
    hm = _height_model_rows(db)
    assert hm["refractivity_n0"] == (315.0, None, "setting")
    assert hm["qnh_hpa"] == (1020.0, None, "setting") and hm["isa_deviation_k"][0] == 0.0


def test_straight_rays_take_refraction_as_a_false_range_bias(refraction_world):
    db, truth = refraction_world
    rms, z_rms = _range_figures(db, truth, RunSettings(refractivity_n0=0.0))
    assert rms["range_m"] > 10.0 and z_rms > 4.0
    assert _height_model_rows(db)["refractivity_n0"][0] == 0.0
