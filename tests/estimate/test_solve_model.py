"""The solver's exact model keeps work between evaluations (sort, Euler radius, aircraft index)
without changing a bit of what it evaluates.  A small seeded simulation of pipeline.sim."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import calibration
from pipeline import sim
from pipeline.estimate import align as align_mod, joint as joint_mod, solve_base, solve_part
from pipeline.estimate.model import Biases
from pipeline.estimate.refraction import Refraction
from pipeline.settings import RunSettings
from pipeline.store import ingest
from pipeline.store.db import connect


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    folder = tmp_path_factory.mktemp("model")
    sim.simulate(folder, seed=4, n_radars=6, hours=0.25, refraction_n0=315.0)
    db = folder / "s.duckdb"
    ingest.ingest(db, [str(folder / "plots.parquet")], folder / "sites.csv")
    settings = RunSettings()
    con = connect(db, read_only=True)
    network = calibration.measured_network(con, settings)
    align_mod.form_groups(con, settings)
    R = len(network)
    biases = Biases(np.linspace(-0.05, 0.05, R), np.linspace(-20.0, 20.0, R), np.zeros(R))
    al = align_mod.align(con, network, biases, settings)
    sel = np.flatnonzero(al.g_used)
    mask = np.r_[np.ones(R * 2, bool), True]
    yield solve_base.Problem(network, biases, al, sel, 2, settings, mask, None, ["refractivity_n0"])
    con.close()


def _reference_e(problem, d_az, d_r, d_glob):
    """The model as written before it kept anything: Refraction.chord_m and an unsorted polar_to_ecef
    (from the alignment's centroids: see the test below that they are their polar coordinates placed)."""
    net, al, sel = problem.network, problem.al, problem.sel
    ridx = al.g_radar[sel]
    r_c, az_c, h_c = al.g_polar[sel, 0], al.g_polar[sel, 1], al.g_polar[sel, 2]
    frames, refr = net.frames, net.refraction
    p0 = al.g_ecef[sel]
    g_b = problem.biases.range_gain[ridx]
    s_new = (refr.slant_m(frames, ridx, r_c, az_c, h_c) * (1.0 + g_b) - d_r) / (1.0 + g_b)
    chord = Refraction(refr.n0 + d_glob[0], refr.scale_height_m).chord_m(frames, ridx, s_new, az_c - d_az, h_c)
    p = np.stack(frames.polar_to_ecef(ridx, chord, az_c - d_az, h_c), -1)
    return al.g_y[sel] + np.einsum("gi,gi->g", p - p0, al.normal_ecef()[al.g_fid[sel]])


def test_alignment_centroids_are_their_polar_coordinates_placed(problem):
    """The model's origin is the alignment's centroid: placing its polar coordinates (the exact
    elevation solve) gives it back within nanometres, far below any residual."""
    al, sel = problem.al, problem.sel
    frames = problem.network.frames
    placed = np.stack(frames.polar_to_ecef(al.g_radar[sel], al.g_polar[sel, 0], al.g_polar[sel, 1],
                                           al.g_polar[sel, 2]), -1)
    gap = np.abs(placed - al.g_ecef[sel])
    assert np.max(gap) < 2e-8 and np.max(np.abs(al.g_ecef[sel])) > 1e6


@pytest.mark.parametrize("parallel_from", [10 ** 9, 0], ids=["one part", "parts on threads"])
def test_model_values_are_the_same_bits_in_any_order_of_evaluation(problem, monkeypatch, parallel_from):
    assert problem.network.refraction is not None and len(problem.sel) > 200
    monkeypatch.setattr(solve_base, "MODEL_PARALLEL_GROUPS", parallel_from)
    # The cold elevation solve is the reference's to the bit (the warm one: the test below).
    monkeypatch.setattr(solve_part, "WARM_ELEVATION", False)
    ridx, e, jac, jac_global = solve_base.model(problem, jacobian="differences")
    G = len(ridx)
    zero = np.zeros(G)
    rng = np.random.default_rng(0)
    points = [(zero, zero, np.zeros(1)), (rng.normal(0, 1e-3, G), zero, np.zeros(1)),
              (zero, rng.normal(0, 2.0, G), np.array([3.0])), (rng.normal(0, 1e-3, G), zero, np.array([-2.0]))]
    # Back and forth, so that the radius kept for an azimuth is used again and replaced.
    for i in (0, 1, 0, 2, 1, 3, 0, 3, 2):
        d_az, d_r, d_glob = points[i]
        np.testing.assert_array_equal(e(d_az, d_r, zero, d_glob), _reference_e(problem, d_az, d_r, d_glob))
    # The Jacobian's columns are forward differences of those same values.
    d_az, d_r, d_glob = points[1]
    e0 = e(d_az, d_r, zero, d_glob)
    J = jac(d_az, d_r, zero, e0, d_glob)
    step = solve_base.AZ_STEP_DEG
    np.testing.assert_array_equal(J[:, 0], (_reference_e(problem, d_az + step, d_r, d_glob) - e0) / step)
    Jg = jac_global(d_az, d_r, zero, e0, d_glob)
    n0_step = solve_base.GLOBAL_STEPS["refractivity_n0"]
    np.testing.assert_array_equal(Jg[:, 0], (_reference_e(problem, d_az, d_r, d_glob + n0_step) - e0) / n0_step)
    # A range-bias increment of 1 m moves the cross-track coordinate by at most its
    # horizontal share, 1 / cos(elevation): under 1.5 m below 48 deg.
    assert 0.05 < np.median(np.abs(J[:, 1])) < 1.0 and np.max(np.abs(J[:, 1])) < 1.5


def test_warm_elevation_solve_is_the_cold_one_within_nanometres(problem, monkeypatch):
    """After a small step the elevation solve starts from the previous evaluation's offsets with one
    Newton step: the same model values as the cold start's two steps within 5e-9 m (a few roundings
    of an ECEF coordinate, 9e-10 m at 6.4e6 m; both are that far from a solve of five steps), on
    every point of a walk (small steps, a jump beyond the warm limits, steps at their edge, back)."""
    G = len(problem.sel)
    rng = np.random.default_rng(1)
    a1, r1 = rng.normal(0, 1e-3, G), rng.normal(0, 2.0, G)
    a3, r3 = rng.normal(0, 1.0, G), rng.normal(0, 3000.0, G)
    # Small steps; a jump beyond the warm limits; steps at the edge of them (0.5 deg, 1 km); back.
    walk = [(a1, r1, 0.0), (a1 + rng.normal(0, 1e-4, G), r1 + rng.normal(0, 0.5, G), 1.0), (a3, r3, -2.0),
            (a3 + rng.uniform(-0.49, 0.49, G), r3 + rng.uniform(-990.0, 990.0, G), 0.0),
            (a1, r1, 0.5), (a1 + 1e-5, r1 + 0.01, 0.5)]
    walk = [(d_az, d_r, np.array([n0])) for d_az, d_r, n0 in walk]
    steps = []
    real = problem.network.frames.solve_trig

    def counted(*args, **kwargs):
        steps.append(args[6])
        return real(*args, **kwargs)
    values = {}
    for warm in (False, True):
        monkeypatch.setattr(solve_part, "WARM_ELEVATION", warm)
        ridx, e, _, _ = solve_base.model(solve_base.Problem(problem.network, problem.biases, problem.al,
                                                            problem.sel, 2, problem.settings, problem.mask,
                                                            None, ["refractivity_n0"]))
        steps.clear()
        monkeypatch.setattr(problem.network.frames, "solve_trig", counted)
        values[warm] = [e(d_az, d_r, np.zeros(G), d_glob) for d_az, d_r, d_glob in walk]
        monkeypatch.undo()
        if warm:
            # Cold only after the two jumps (the first point starts from the origin's placement).
            assert steps.count(1) == 2 * steps.count(2) > 0
        else:
            assert set(steps) == {2}
    for cold, warm in zip(values[False], values[True]):
        assert np.isfinite(cold).mean() > 0.99
        np.testing.assert_allclose(warm, cold, rtol=0, atol=5e-9, equal_nan=True)


@pytest.mark.parametrize("parallel_from", [10 ** 9, 0], ids=["one part", "parts on threads"])
def test_analytic_jacobian_is_the_derivative_of_the_model(problem, monkeypatch, parallel_from):
    """Every analytic column (with range gain, refractivity, height) against central differences
    of the exact model, whose truncation error over these steps is ~1e-9 of a column."""
    import dataclasses
    monkeypatch.setattr(solve_base, "MODEL_PARALLEL_GROUPS", parallel_from)
    gain = dataclasses.replace(problem, k=3, mask=np.r_[np.ones(len(problem.network) * 3, bool), True])
    ridx, e, jac, jac_global = solve_base.model(gain, jacobian="analytic")
    G = len(ridx)
    rng = np.random.default_rng(3)
    d_az, d_r, d_g = rng.normal(0, 1e-3, G), rng.normal(0, 2.0, G), rng.normal(0, 1e-5, G)
    d_glob, a = np.array([4.0]), rng.normal(0, 3.0, G)
    e0 = e(d_az, d_r, d_g, d_glob, a)
    J, Jg = jac(d_az, d_r, d_g, e0, d_glob, a), jac_global(d_az, d_r, d_g, e0, d_glob, a)

    def central(i, h):
        args = [d_az, d_r, d_g, d_glob]
        up, down = list(args), list(args)
        up[i], down[i] = args[i] + h, args[i] - h
        return (e(*up, a) - e(*down, a)) / (2 * h)

    for col, ref in ((J[:, 0], central(0, 1e-4)), (J[:, 1], central(1, 0.1)), (J[:, 2], central(2, 1e-6)),
                     (Jg[:, 0], central(3, 1.0))):
        assert np.max(np.abs(col - ref)) < 1e-6 * np.max(np.abs(ref))
    # The aircraft offset's column is that of the range bias.
    np.testing.assert_allclose((e(d_az, d_r, d_g, d_glob, a + 0.1) - e(d_az, d_r, d_g, d_glob, a - 0.1)) / 0.2,
                               J[:, 1], rtol=0, atol=1e-6 * np.max(np.abs(J[:, 1])))
    # de/dh (the height parameters' columns are it times dh/dtheta) from a part's own derivatives.
    part = solve_part.PartModel(gain, np.arange(G))
    _, state = part.e(d_az, d_r, d_g, d_glob, a)
    de_dh = part.derivatives(state)[:, 3]
    ref = (part.e(d_az, d_r, d_g, d_glob, a, 0.5)[0] - part.e(d_az, d_r, d_g, d_glob, a, -0.5)[0]) / 1.0
    assert np.max(np.abs(de_dh - ref)) < 1e-6 * np.max(np.abs(ref))
    # Asked at a point other than the last evaluations', it evaluates that point itself (its elevation
    # solve warm from the evaluation before: the model within 1e-9 m, the test above).
    e(np.zeros(G), np.zeros(G), np.zeros(G), d_glob, a)
    e(np.zeros(G), np.ones(G), np.zeros(G), d_glob, a)
    np.testing.assert_allclose(jac(d_az, d_r, d_g, e0, d_glob, a), J, rtol=1e-9, atol=0)


def test_the_model_at_no_increment_is_the_alignments_placement(problem):
    """The origin's value and derivatives, not evaluated, against an evaluation there (a range step of 1e-300 m)."""
    G = len(problem.sel)
    part = solve_part.PartModel(problem, slice(0, G))
    z, d_glob = np.zeros(G), np.zeros(1)
    value, state = part.e(z, z, z, d_glob, z)
    assert part.e(z, z, z, d_glob, None)[0] is value          # made once
    evaluated, at = part.e(z, np.full(G, 1e-300), z, d_glob, z)
    np.testing.assert_array_equal(value, problem.al.g_y[problem.sel])
    np.testing.assert_allclose(evaluated, value, rtol=0, atol=1e-6)
    np.testing.assert_allclose(part.derivatives(state), part.derivatives(at), rtol=1e-8, atol=1e-12)
    assert np.median(np.abs(part.e(z, np.full(G, 1.0), z, d_glob, z)[0] - value)) > 0.05    # a real step


def _reference_aircraft_index(al, sel):
    """The aircraft index as made before it was vectorised: a Python key per group, np.unique on objects."""
    fids = al.g_fid[sel]
    keys = np.array([joint_mod.aircraft_key(v, f) for v, f in zip(np.asarray(al.f_aircraft, dtype=object)[fids],
                                                                   fids)], dtype=object)
    uniq, inv = np.unique(keys, return_inverse=True)
    return inv.astype(np.int64), len(uniq), uniq


def test_fragments_and_aircraft_are_made_once_per_problem_as_before(problem, monkeypatch):
    al, sel = problem.al, problem.sel
    fresh = solve_base.Problem(problem.network, problem.biases, al, sel, problem.k, problem.settings,
                               problem.mask, None, problem.global_names)
    calls = []
    real = joint_mod.aircraft_index
    monkeypatch.setattr(joint_mod, "aircraft_index", lambda a, s: calls.append(len(s)) or real(a, s))
    first = fresh.aircraft()
    assert fresh.aircraft() is first
    # Once per problem, over one group of each of its fragments.
    assert calls == [len(np.unique(al.g_fid[sel]))] and calls[0] < len(sel)
    for a, b in zip(first, _reference_aircraft_index(al, sel)):
        np.testing.assert_array_equal(a, b)
    # Fragments without an aircraft id are clusters of their own, keyed by fragment.
    no_id = al.f_aircraft.copy()
    no_id[al.g_fid[sel[::7]]] = None
    anonymous = type("Al", (), {"g_fid": al.g_fid, "f_aircraft": no_id})()
    for a, b in zip(real(anonymous, sel), _reference_aircraft_index(anonymous, sel)):
        np.testing.assert_array_equal(a, b)
    fid_local, n_frag = fresh.fragments()
    uniq, inv = np.unique(al.g_fid[sel], return_inverse=True)
    np.testing.assert_array_equal(fid_local, inv)
    assert n_frag == len(uniq)
    _, _, first_group = solve_base.local_fragments(al, sel[::-1])
    np.testing.assert_array_equal(first_group, np.unique(al.g_fid[sel[::-1]], return_index=True)[1])


def test_fragment_offsets_are_those_of_their_aircraft(problem):
    from pipeline.estimate.solve import _fragment_offsets_m
    al = problem.al
    _, _, ids = problem.aircraft()
    offsets = np.arange(len(ids), dtype=float) + 1.0
    lookup = dict(zip(ids[::2], offsets[::2]))        # half the aircraft: the others' fragments get 0
    expected = np.array([lookup.get(joint_mod.aircraft_key(v, f), 0.0) for f, v in enumerate(al.f_aircraft)])
    got = _fragment_offsets_m(problem.fragment_keys(), ids[::2], offsets[::2])
    np.testing.assert_array_equal(got, expected)
    assert np.count_nonzero(got) > 10 and np.count_nonzero(got == 0) > 10


def test_model_without_global_parameters(problem):
    """No global parameter: the model takes no d_glob, and its global Jacobian has no column."""
    import dataclasses
    bare = dataclasses.replace(problem, global_names=[], mask=problem.mask[:-1])
    ridx, e, jac, jac_global = solve_base.model(bare)
    zero = np.zeros(len(ridx))
    e0 = e(zero, zero, zero)
    np.testing.assert_array_equal(e0, e(zero, zero, zero, np.zeros(0)))
    assert jac_global(zero, zero, zero, e0, np.zeros(0)).shape == (len(ridx), 0)
    assert jac(zero, zero, zero, e0).shape == (len(ridx), 2)


def test_derivatives_in_cache_sized_pieces_are_the_same_bits(problem, monkeypatch):
    """The analytic Jacobian made piece by piece (several pieces here) is the one made in one pass."""
    import dataclasses
    from pipeline.estimate import solve_jacobian
    G = len(problem.sel)
    rng = np.random.default_rng(2)
    d_az, d_r, zero, d_glob = rng.normal(0, 1e-3, G), rng.normal(0, 2.0, G), np.zeros(G), np.array([2.0])
    columns = []
    for size in (10 ** 9, 97):
        monkeypatch.setattr(solve_jacobian, "PIECE_GROUPS", size)
        fresh = dataclasses.replace(problem, _made={})
        _, e, jac, jac_global = solve_base.model(fresh, jacobian="analytic")
        e0 = e(d_az, d_r, zero, d_glob)
        columns.append(np.column_stack([jac(d_az, d_r, zero, e0, d_glob), jac_global(d_az, d_r, zero, e0, d_glob)]))
    assert G > 5 * 97 and np.isfinite(columns[0]).all() and np.all(np.abs(columns[0][:, 0]) > 0)
    np.testing.assert_array_equal(columns[1], columns[0])


def test_derivatives_take_the_evaluations_sines_of_azimuth_bit_for_bit(problem):
    """The Jacobian from the evaluation's own (sin, cos) of the azimuth (kept with its Euler radius) is
    the one from the sines made again (solve_jacobian.sin_cos_deg of the state's azimuth)."""
    import dataclasses
    from pipeline.estimate import solve_jacobian
    from pipeline.estimate.solve_part import PartModel
    G = len(problem.sel)
    rng = np.random.default_rng(3)
    d_az, d_r, zero = rng.normal(0, 1e-3, G), rng.normal(0, 2.0, G), np.zeros(G)
    part = PartModel(dataclasses.replace(problem, _made={}), slice(0, G))
    _, state = part.e(d_az, d_r, zero, np.array([2.0]))
    assert state.sin_cos_az is not None
    np.testing.assert_array_equal(state.sin_cos_az[0], solve_jacobian.sin_cos_deg(state.az_deg)[0])
    kept = part.derivatives(state)
    again = part.derivatives(dataclasses.replace(state, sin_cos_az=None))
    assert np.isfinite(kept).all() and np.all(np.abs(kept[:, 0]) > 0)
    np.testing.assert_array_equal(kept, again)


def test_fragment_offsets_with_the_fits_own_aircraft_are_those_looked_up(problem):
    """The fragments of the fit's groups take their aircraft's offset from the fit's aircraft index;
    only the other fragments' keys are looked up: the offsets of every key looked up."""
    from pipeline.estimate.solve import _fragment_offsets_m
    al, sel = problem.al, problem.sel[::3]        # a third of the groups: many fragments outside
    index, _, ids = solve_base.aircraft_index(al, sel)
    offsets = np.arange(len(ids), dtype=float) + 1.0
    keys = problem.fragment_keys()
    expected = _fragment_offsets_m(keys, ids, offsets)
    got = _fragment_offsets_m(keys, ids, offsets, (al.g_fid[sel], index))
    outside = np.setdiff1d(np.arange(al.n_fragments), al.g_fid[sel])
    assert len(outside) > 10 and np.count_nonzero(expected[outside]) > 10
    np.testing.assert_array_equal(got, expected)
