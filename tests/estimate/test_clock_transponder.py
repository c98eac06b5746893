"""Per-aircraft transponder range offsets do not leak into the clock offsets (seeded simulation)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import simulated_store
from pipeline import calibration
from pipeline.estimate import timing
from pipeline.settings import RunSettings
from pipeline.store.db import connect

SIM = dict(seed=7, n_radars=6, hours=0.25, n_aircraft_concurrent=150, transponder_delay_sigma_m=60.0,
           outlier_fraction=0.0)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("transponder")
    db = simulated_store(folder, SIM, "db.duckdb")
    truth = json.loads((folder / "sim" / "truth.json").read_text())
    settings = RunSettings()
    con = connect(db, read_only=True)
    out = calibration.calibrate(con, calibration.measured_network(con, settings), settings)
    yield con, out, truth, settings
    con.close()


def _errors(calibrated, fragment_range_offset_m):
    con, out, truth, settings = calibrated
    t = timing.clock_offsets(con, out.network, out.biases, out.alignment, settings, out.increment.estimable,
                             fragment_range_offset_m=fragment_range_offset_m)
    true = np.array([{r["radar_id"]: r for r in truth["radars"]}[i]["time_offset_s"] for i in out.network.radar_ids])
    m = t.estimable
    err = (t.offset_s - true)[m]
    return err - err.mean(), t.sigma_s[m]


def test_known_transponder_offsets_remove_their_leak_into_the_clocks(calibrated):
    _, out, truth, _ = calibrated
    per_aircraft = truth["effects"]["transponder"]["range_offset_m"]
    rho = np.array([per_aircraft[a] for a in out.alignment.f_aircraft])
    leaky, _ = _errors(calibrated, None)
    clean, sigma = _errors(calibrated, rho)
    rms = (lambda e: float(np.sqrt(np.mean(e ** 2))))
    print(f"clock RMS: {rms(leaky) * 1e3:.1f} ms without, {rms(clean) * 1e3:.1f} ms with the offsets")
    assert rms(clean) < 0.6 * rms(leaky)
    assert rms(clean / sigma) < 2.0
    # Zero offsets change nothing: None is the same as a vector of zeros.
    zero, _ = _errors(calibrated, np.zeros(len(rho)))
    assert zero == pytest.approx(leaky, abs=1e-12)


def test_a_clock_anchor_makes_the_run_offsets_absolute(calibrated):
    from pipeline.estimate.anchors import Anchors, ClockAnchor
    con, out, truth, settings = calibrated
    true = np.array([{r["radar_id"]: r for r in truth["radars"]}[i]["time_offset_s"] for i in out.network.radar_ids])
    anchors = Anchors(clock=[ClockAnchor(0, float(true[0]), 0.001)], source="adsb")
    t = timing.clock_offsets(con, out.network, out.biases, out.alignment, settings, out.increment.estimable,
                             anchors=anchors)
    rel = timing.clock_offsets(con, out.network, out.biases, out.alignment, settings, out.increment.estimable)
    assert t.absolute and t.time_reference == "adsb" and "absolute" in t.gauge
    assert not rel.absolute and rel.time_reference == "mean-zero"
    m = t.estimable
    assert t.offset_s[0] == pytest.approx(true[0], abs=0.002)
    # The others follow through the pairs: as relative offsets, shifted to the anchor.
    assert t.offset_s[m] - t.offset_s[0] == pytest.approx(rel.offset_s[m] - rel.offset_s[0], abs=1e-3)
    assert np.sqrt(np.mean((t.offset_s[m] - true[m]) ** 2)) < 0.1
