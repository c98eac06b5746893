"""The fast alignment passes give the run the first forms gave it (within rounding).

A seeded simulation (8 radars, 0.5 h, an exponential atmosphere) is calibrated
twice: with the Newton chord and with the first fixed-point chord (the
reference kept in :mod:`pipeline.estimate.refraction`) patched back in; the
alignment groups' sums and the biases must agree far below their errors.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from conftest import simulated_store
from pipeline import run as run_mod
from pipeline.estimate import align, align_plots, heights, refraction, solve_base
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.measurement import height_model_of, refraction_of
from pipeline.settings import RunSettings
from pipeline.store import db as store
from pipeline.store.sites import load_sites

SIM = dict(seed=11, n_radars=8, hours=0.5, n_aircraft_concurrent=80, refraction_n0=315.0)


@pytest.fixture(scope="module")
def store_db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("alignfast")
    db = simulated_store(folder, SIM, "radalign.duckdb")
    return db


def _reference_chord(monkeypatch):
    monkeypatch.setattr(refraction, "chord_from_slant_m", refraction._reference_chord_from_slant_m)
    monkeypatch.setattr(solve_base, "chord_from_slant_m", refraction._reference_chord_from_slant_m)


def _group_sums(db, biases_of):
    con = store.connect(db, read_only=True)
    try:
        settings = RunSettings()
        heights.register_sql(con, height_model_of(settings))
        net = Network(load_sites(con), refraction=refraction_of(settings))
        align.form_groups(con, settings)
        cols, g_radar = align.group_table(con, net)
        return [align_plots.group_sums(con, align.window_params(settings), settings, net, biases_of(len(net)),
                                       g_radar, int(cols["n_plots"].sum())) for _ in range(2)]
    finally:
        con.close()


def test_group_sums_match_the_reference_chord(store_db, monkeypatch):
    """Streamed-and-kept and kept passes, Newton chord vs fixed point: centroids within 1e-4 m."""
    def biases_of(n):
        rng = np.random.default_rng(5)
        return Biases(rng.uniform(-0.3, 0.3, n), rng.uniform(-200.0, 200.0, n), rng.uniform(-1e-4, 1e-4, n))
    fast = _group_sums(store_db, biases_of)
    _reference_chord(monkeypatch)
    ref = _group_sums(store_db, biases_of)
    for f, r in zip(fast, ref):
        n = r[9]
        assert n.sum() > 2e4 and np.array_equal(f[9], n)
        np.testing.assert_allclose(f[:3] / n, r[:3] / n, rtol=0, atol=1e-4)
        # Second moments about the centroid (cross-track scatter is tens of metres).
        cf = f[3:6] / n - (f[:3] / n) ** 2
        cr = r[3:6] / n - (r[:3] / n) ** 2
        np.testing.assert_allclose(cf, cr, rtol=1e-9, atol=0.05)


def test_run_biases_match_the_reference_chord(store_db, tmp_path, monkeypatch):
    outs = []
    for patch in (False, True):
        if patch:
            _reference_chord(monkeypatch)
        db = tmp_path / f"run{int(patch)}.duckdb"
        shutil.copy(store_db, db)
        res = run_mod.run(db, RunSettings())
        assert res.status == "success"
        outs.append(res.output)
    fast, ref = outs
    assert np.all(fast.increment.estimable == ref.increment.estimable) and fast.increment.estimable.sum() >= 6
    np.testing.assert_allclose(fast.biases.azimuth_deg, ref.biases.azimuth_deg, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fast.biases.range_m, ref.biases.range_m, rtol=0, atol=1e-3)
    np.testing.assert_allclose(fast.biases.range_gain, ref.biases.range_gain, rtol=0, atol=1e-9)
    assert np.ptp(ref.biases.range_m) > 1.0                     # biases that are not trivially zero
