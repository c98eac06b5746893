"""No Gauss-Newton step may poison the solve (issue 12, section 3).

A group whose corrected slant range falls below its height difference has no
position (``polar_to_ecef`` gives NaN).  Before the damped solver, one such
group at the first trial point made the normal matrix NaN, and every radar
came out "too little variety of geometry" with 0 fragments used.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import ingest_tables, query
from pipeline import run as run_mod
from pipeline import sim
from pipeline.demo import compare_with_truth
from pipeline.estimate import align as align_mod
from pipeline.estimate import solve
from pipeline.estimate.model import Biases, Network
from pipeline.estimate.solve_base import SolverBug
from pipeline.settings import RunSettings
from pipeline.store.db import connect
from pipeline.store.sites import load_sites

VICTIM = 0            # a radar with a +1 km range bias: the first step lowers its ranges by ~1 km


@pytest.fixture(scope="module")
def stored_case(tmp_path_factory):
    """A small network with speed changes, the victim's range bias +1 km, ingested."""
    tmp = tmp_path_factory.mktemp("safe")
    case = sim.simulate_scenario(sim.ScenarioConfig(seed=2, n_radars=6, hours=0.3, speed_change_fraction=0.04,
                                                    biases={VICTIM: {"range_bias_m": 1000.0}}))
    ingest_tables(tmp / "s.duckdb", case.plots, case.sites, tmp)
    return case, tmp


@pytest.fixture(scope="module")
def first_alignment(stored_case):
    """The first iteration's alignment (zero biases) of a small network."""
    case, tmp = stored_case
    settings = RunSettings()
    con = connect(tmp / "s.duckdb", read_only=True)
    try:
        network = Network(load_sites(con))
        align_mod.form_groups(con, settings)
        al = align_mod.align(con, network, Biases.zeros(len(network)), settings)
    finally:
        con.close()
    return network, al, settings


def _close_to_the_radar(network, al, n_groups: int):
    """Copy of ``al`` with the victim's first used groups moved to 300 m of slant range above
    their height difference: a correction of more than 300 m leaves them without a position."""
    bad = np.flatnonzero(al.g_used & (al.g_radar == VICTIM))[:n_groups]
    polar = al.g_polar.copy()
    site_h = network.sites[VICTIM].height_m
    polar[bad, 0] = polar[bad, 2] - site_h + 300.0
    # The centroids moved with them (the model starts from the alignment's centroids).
    ecef = al.g_ecef.copy()
    ecef[bad] = np.stack(network.frames.polar_to_ecef(al.g_radar[bad], polar[bad, 0], polar[bad, 1], polar[bad, 2]),
                         -1)
    assert np.isfinite(ecef[bad]).all()
    return align_mod.Alignment(**{**al.__dict__, "g_polar": polar, "g_ecef": ecef}), bad


def test_groups_without_a_position_are_left_out_and_counted(first_alignment):
    network, al, settings = first_alignment
    clean = solve.solve_increment(network, Biases.zeros(len(network)), al, settings)
    # One group of the clean data passes nearly overhead (its noise, projected on
    # the ground at elevation, lets it pass the gate): the first step leaves it out.
    assert clean.estimable.all() and clean.groups_not_finite <= 1
    poisoned_al, bad = _close_to_the_radar(network, al, 3)
    inc = solve.solve_increment(network, Biases.zeros(len(network)), poisoned_al, settings)
    # Before: NaN normal matrix, every radar "cannot be separated", 0 fragments used.
    assert inc.estimable.all(), inc.reason
    assert inc.groups_not_finite == len(bad) + clean.groups_not_finite
    assert np.isnan(inc.g_residual[bad]).all()
    assert np.isfinite(inc.cov[np.diag_indices_from(inc.cov)]).all()
    assert inc.delta.range_m[VICTIM] == pytest.approx(1000.0, abs=20.0)
    # Three groups of hundreds left out: the increment is that of the clean solve.
    assert np.max(np.abs(inc.delta.azimuth_deg - clean.delta.azimuth_deg)) < 5e-4
    assert np.max(np.abs(inc.delta.range_m - clean.delta.range_m)) < 3.0


def test_paper_estimator_leaves_them_out_too(first_alignment):
    network, al, settings = first_alignment
    paper = RunSettings(estimator="paper")
    natural = solve.solve_increment(network, Biases.zeros(len(network)), al, paper).groups_not_finite
    poisoned_al, bad = _close_to_the_radar(network, al, 3)
    inc = solve.solve_increment(network, Biases.zeros(len(network)), poisoned_al, paper)
    assert inc.estimable.all(), inc.reason
    assert inc.groups_not_finite == len(bad) + natural
    assert inc.delta.range_m[VICTIM] == pytest.approx(1000.0, abs=50.0)


def test_a_non_finite_normal_matrix_is_a_bug_not_a_verdict(first_alignment):
    """A NaN modelled sigma (an upstream bug) must not turn into "not estimable" for every radar."""
    network, al, settings = first_alignment
    sigma = al.g_sigma_y.copy()
    sigma[np.flatnonzero(al.g_used)[0]] = np.nan
    broken = align_mod.Alignment(**{**al.__dict__, "g_sigma_y": sigma})
    with pytest.raises(SolverBug, match="normal matrix is not finite"):
        solve.solve_increment(network, Biases.zeros(len(network)), broken, settings)


def test_poisoned_first_iteration_still_recovers_the_biases(stored_case, first_alignment, monkeypatch):
    """End to end: the first alignment has three groups without a position after the first step.

    Before: the run was stored as success with every radar "cannot be separated"
    and 0 fragments used.  Now they are left out of that step (counted in
    run_iterations), and the biases come out as on the clean data.
    """
    case, tmp = stored_case
    network, al, settings = first_alignment
    natural = solve.solve_increment(network, Biases.zeros(len(network)), al, settings).groups_not_finite
    real = align_mod.align
    calls = []

    def first_one_poisoned(con, network, biases, settings, **kw):
        al = real(con, network, biases, settings, **kw)
        calls.append(1)
        return _close_to_the_radar(network, al, 3)[0] if len(calls) == 1 else al
    monkeypatch.setattr(align_mod, "align", first_one_poisoned)
    # The simulated world has straight rays and no transponder delays: the run is told so.
    res = run_mod.run(tmp / "s.duckdb", RunSettings(refractivity_n0=0.0, transponder_sigma_m=0.0))
    out = res.output
    assert res.status == "success" and out.increment.estimable.all(), out.increment.reason
    _, _, rms = compare_with_truth(out, case.truth)
    # The accuracy of this small network's clean run (0.0012 deg, 2.5 m, 5.6 ms), with margin.
    assert rms["azimuth_deg"] < 0.002 and rms["range_m"] < 4.0 and rms["time_offset_s"] < 0.010, rms
    counts = query(tmp / "s.duckdb", "SELECT iteration, groups_not_finite FROM run_iterations "
                                     "WHERE run_id = ? ORDER BY iteration", [res.run_id])
    assert counts[0] == (1, 3 + natural) and all(g == 0 for _, g in counts[1:])
