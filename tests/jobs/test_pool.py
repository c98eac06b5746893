"""Pooled multi-day run (radalign run --pool-days): equal to the one-process run on the same plots,
recovers the simulator's biases, fails whole on a bad day, Ctrl-C, the CLI round trip."""
from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import json
import shutil

import numpy as np
import pytest

from conftest import cli, query
from pipeline.errors import InputError, Interrupted, RadalignError
from pipeline.jobs import pool
from pipeline.jobs.backfill_archive import write_daily_archive

DAY1 = dt.date(2026, 1, 15)
N_DAYS = 3
END = DAY1 + dt.timedelta(days=N_DAYS)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """Three days of a 6-radar network, 0.15 h a day, in date=YYYY-MM-DD folders."""
    root = tmp_path_factory.mktemp("archive")
    write_daily_archive(root, DAY1, N_DAYS, hours_per_day=0.15, n_radars=6, seed=5)
    _fly_again(root, DAY1, DAY1 + dt.timedelta(days=1))
    return root


def _fly_again(root, first, second, n_aircraft=40):
    """Give ``n_aircraft`` aircraft of the ``second`` day's traffic the ids of aircraft of the
    ``first`` day's (the simulator draws new ids each day; a real fleet flies again)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def ids(day):
        return {a for f in root.glob(f"date=*/sim-{day}.parquet")
                for a in pq.read_table(f, columns=["aircraft_id"])["aircraft_id"].to_pylist()}
    old, new = ids(first), ids(second)
    rename = dict(zip(sorted(new - old)[:n_aircraft], sorted(old - new)[:n_aircraft]))
    for f in root.glob(f"date=*/sim-{second}.parquet"):
        t = pq.read_table(f)
        i = t.schema.get_field_index("aircraft_id")
        column = pa.array([rename.get(a, a) for a in t["aircraft_id"].to_pylist()], t.schema.field(i).type)
        pq.write_table(t.set_column(i, t.schema.field(i), column), f)


def _glob(root) -> str:
    return str(root / "date=*" / "*.parquet")


def _pooled(db, root, end=END, **kw):
    """A pooled run on a LocalCluster of threads in this process (quick to start)."""
    kw.setdefault("n_workers", 2)
    return pool.pooled_run(db, DAY1, end, _glob(root), root / "sites.csv", processes=False, **kw)


@pytest.fixture(scope="module")
def one_process(archive, tmp_path_factory):
    """The reference: every file ingested into one store, then what `radalign run --from D1 --to D2` runs."""
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    from pipeline.store import ingest
    db = tmp_path_factory.mktemp("ref") / "ref.duckdb"
    ingest.ingest(db, [_glob(archive)], archive / "sites.csv")
    window = dataclasses.replace(_world(archive), time_from=dt.datetime(2026, 1, 15),
                                 time_to=dt.datetime(2026, 1, 18))
    return db, run_mod.run(db, window).run_id


def _world(archive):
    """Settings with the archive's measurement model (the nominal world has straight rays: a run
    that assumed a standard atmosphere, held there by its prior, would measure that, not the pool).
    The aircraft offsets stay modelled (the shipped prior, though this world has none): the pooled
    days must carry one offset per aircraft across days."""
    from pipeline.estimate.measurement import known_from_truth
    from pipeline.settings import RunSettings
    known = known_from_truth(json.loads((archive / "truth.json").read_text()))
    return dataclasses.replace(known, transponder_sigma_m=RunSettings().transponder_sigma_m)


@pytest.fixture(scope="module")
def pooled(archive, tmp_path_factory):
    db = tmp_path_factory.mktemp("pool") / "pool.duckdb"
    return db, _pooled(db, archive, settings=_world(archive))


def _biases(db, run_id):
    return query(db, "SELECT radar_id, azimuth_bias_deg, range_bias_m, estimable FROM radar_bias "
                     "WHERE run_id = ? ORDER BY radar_id", [run_id])


def _clocks(db, run_id):
    return query(db, "SELECT radar_id, time_offset_s FROM radar_time_offset WHERE run_id = ? ORDER BY radar_id",
                 [run_id])


def test_pooled_run_recovers_the_injected_biases(pooled, archive):
    # First in the file: the module's archive and pooled run are made here, the reference in the next test.
    db, run_id = pooled
    truth = {r["radar_id"]: r for r in json.loads((archive / "truth.json").read_text())["radars"]}
    for rid, az, rg, _ in _biases(db, run_id):
        assert abs(az - truth[rid]["azimuth_bias_deg"]) < 0.01, rid
        assert abs(rg - truth[rid]["range_bias_m"]) < 10.0, rid
    # Clock offsets are relative (mean zero over the radars): compare with the truth's centred offsets.
    clocks = dict(_clocks(db, run_id))
    true_s = np.array([truth[r]["time_offset_s"] for r in clocks])
    est_s = np.array(list(clocks.values()))
    assert np.max(np.abs((est_s - est_s.mean()) - (true_s - true_s.mean()))) < 0.1


def test_pooled_equals_the_one_process_run(pooled, one_process):
    db, run_id = pooled
    ref_db, ref_id = one_process
    got, want = _biases(db, run_id), _biases(ref_db, ref_id)
    assert [r[0] for r in got] == [r[0] for r in want] and len(got) == 6
    assert [r[3] for r in got] == [r[3] for r in want] == [True] * 6
    for g, w in zip(got, want):
        assert abs(g[1] - w[1]) < 1e-6, (g, w)
        assert abs(g[2] - w[2]) < 1e-3, (g, w)
    clocks, ref_clocks = _clocks(db, run_id), _clocks(ref_db, ref_id)
    assert len(clocks) == 6 and [c[0] for c in clocks] == [c[0] for c in ref_clocks]
    for g, w in zip(clocks, ref_clocks):
        assert abs(g[1] - w[1]) < 1e-6, (g, w)
    # The same fragments and plots, the same number of iterations.
    cols = "n_plots, n_fragments, n_fragments_used, n_iterations, time_from, time_to"
    assert query(db, f"SELECT {cols} FROM runs WHERE run_id = ?", [run_id]) == \
        query(ref_db, f"SELECT {cols} FROM runs WHERE run_id = ?", [ref_id])


def test_an_aircraft_of_two_days_is_one_aircraft(pooled, one_process):
    """One range offset per aircraft id over the window, as in the one-process run, and the
    standard errors (clustered by aircraft) equal too."""
    db, run_id = pooled
    ref_db, ref_id = one_process
    two_days = query(ref_db, "SELECT aircraft_id FROM fragment WHERE run_id = ? AND used GROUP BY aircraft_id "
                             "HAVING count(DISTINCT CAST(start_time AS DATE)) > 1", [ref_id])
    assert len(two_days) >= 5          # the archive has such aircraft: this test means something
    sql = ("SELECT aircraft_id, range_offset_m, range_offset_sigma_m, n_fragments FROM aircraft_range_offset "
           "WHERE run_id = ? ORDER BY aircraft_id")
    got, want = query(db, sql, [run_id]), query(ref_db, sql, [ref_id])
    assert len(got) == len(want) == len({g[0] for g in got}) > 0
    assert {a for (a,) in two_days} <= {g[0] for g in got}
    for g, w in zip(got, want):
        assert g[0] == w[0] and g[3] == w[3]
        assert abs(g[1] - w[1]) < 1e-3 and abs(g[2] - w[2]) < 1e-3, (g, w)
    sigmas = ("SELECT b.radar_id, b.azimuth_bias_sigma_deg, b.range_bias_sigma_m, t.time_offset_sigma_s "
              "FROM radar_bias b JOIN radar_time_offset t USING (run_id, radar_id) WHERE run_id = ? ORDER BY 1")
    for g, w in zip(query(db, sigmas, [run_id]), query(ref_db, sigmas, [ref_id])):
        assert g[0] == w[0]
        assert abs(g[1] - w[1]) < 1e-9 and abs(g[2] - w[2]) < 1e-6 and abs(g[3] - w[3]) < 1e-9, (g, w)


def test_pooled_run_row_and_tables(pooled, archive):
    db, run_id = pooled
    status, workflow, t_from, t_to, files = query(
        db, "SELECT status, workflow, time_from, time_to, input_files_json FROM runs WHERE run_id = ?",
        [run_id])[0]
    assert (status, workflow) == ("success", "pooled")
    assert (t_from, t_to) == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 18))
    # The window's day folders only (a radar whose clock runs behind puts plots into 2026-01-14's).
    in_window = [p for k in range(N_DAYS) for p in archive.glob(f"date={DAY1 + dt.timedelta(days=k)}/*.parquet")]
    assert sorted(json.loads(files)) == sorted(str(p.resolve()) for p in in_window)
    # Fragments of every day, numbered once over the window.
    days = query(db, "SELECT DISTINCT CAST(start_time AS DATE) FROM fragment WHERE run_id = ? ORDER BY 1", [run_id])
    assert [d[0] for d in days] == [DAY1 + dt.timedelta(days=k) for k in range(N_DAYS)]
    assert query(db, "SELECT count(DISTINCT fragment_id) = count(*) FROM fragment WHERE run_id = ?", [run_id])[0][0]


def test_a_failing_day_fails_the_run_naming_the_day(archive, tmp_path):
    root = tmp_path / "archive"
    shutil.copytree(archive, root)
    bad = DAY1 + dt.timedelta(days=1)
    for f in (root / f"date={bad}").glob("*.parquet"):
        f.write_bytes(b"not a parquet file")
    db = tmp_path / "pool.duckdb"
    with pytest.raises(RadalignError, match=f"day {bad}"):
        _pooled(db, root)
    status, message = query(db, "SELECT status, message FROM runs")[0]
    assert status == "failed" and str(bad) in message
    # Nothing half-written: no result rows at all.
    assert query(db, "SELECT count(*) FROM radar_bias")[0][0] == 0
    assert query(db, "SELECT count(*) FROM fragment")[0][0] == 0


def test_a_day_without_files_is_refused_before_anything_runs(archive, tmp_path):
    root = tmp_path / "archive"
    shutil.copytree(archive, root)
    gone = DAY1 + dt.timedelta(days=2)
    shutil.rmtree(root / f"date={gone}")
    db = tmp_path / "pool.duckdb"
    with pytest.raises(InputError, match=str(gone)):
        _pooled(db, root)
    assert not db.exists() or query(db, "SELECT count(*) FROM runs")[0][0] == 0


def test_settings_a_pooled_run_cannot_honour_are_refused():
    from pipeline.settings import RunSettings
    with pytest.raises(InputError, match="divides a day"):
        pool.pool_settings(RunSettings(fragment_s=7.0), DAY1, END)
    with pytest.raises(InputError, match="reference"):
        pool.pool_settings(RunSettings(reference="adsb"), DAY1, END)
    s = pool.pool_settings(RunSettings(), DAY1, END)
    assert (s.time_from, s.time_to) == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 18))


def test_ctrl_c_marks_the_pooled_run_interrupted(archive, tmp_path):
    db = tmp_path / "pool.duckdb"

    def progress(label, total):
        def advance(n):
            raise KeyboardInterrupt
        return advance
    with pytest.raises(Interrupted):
        _pooled(db, archive, end=DAY1 + dt.timedelta(days=2), progress=progress)
    status, message = query(db, "SELECT status, message FROM runs")[0]
    assert status == "interrupted" and "Ctrl-C" in message
    assert query(db, "SELECT count(*) FROM radar_bias")[0][0] == 0


def test_cli_pool_days_round_trip(archive, tmp_path, one_process, monkeypatch):
    """`radalign run --pool-days` on one day: exit 0, the biases printed, one pooled run equal to the
    one-process run of that day.  In this process, its cluster of threads (worker processes take
    10 s to start and stop: the subprocess tests below check the exit codes)."""
    from typer.testing import CliRunner
    from pipeline import cli as cli_mod, run as run_mod
    from pipeline.settings import RunSettings
    monkeypatch.setattr(pool, "pooled_run", functools.partial(pool.pooled_run, processes=False))
    db = tmp_path / "cli.duckdb"
    end = DAY1 + dt.timedelta(days=1)
    r = CliRunner().invoke(cli_mod.app, ["run", "--pool-days", "--from", DAY1.isoformat(), "--to", end.isoformat(),
                                         "--plots", _glob(archive), "--sites", str(archive / "sites.csv"),
                                         "--workers", "1", "--db", str(db)])
    assert r.exit_code == 0, r.output
    assert "R01" in r.stdout
    run_id, workflow, t_to = query(db, "SELECT run_id, workflow, time_to FROM runs")[0]
    assert workflow == "pooled" and t_to == dt.datetime(2026, 1, 16)
    ref_db = one_process[0]
    ref = run_mod.run(ref_db, RunSettings(time_from=dt.datetime(2026, 1, 15), time_to=dt.datetime(2026, 1, 16)))
    got, want = _biases(db, run_id), _biases(ref_db, ref.run_id)
    assert len(got) == len(want) == 6
    for g, w in zip(got, want):
        assert abs(g[1] - w[1]) < 1e-6 and abs(g[2] - w[2]) < 1e-3, (g, w)


@pytest.mark.parametrize("args, message", [
    (["--pool-days", "--from", "2026-01-15", "--to", "2026-01-16"],
     "Error: --pool-days needs --plots GLOB (the archive's date=YYYY-MM-DD/*.parquet files)"),
    (["--plots", "a/date=*/*.parquet", "--workers", "2"], "Error: --plots, --workers: only with --pool-days"),
    (["--pool-days", "--from", "2026-01-15T06:00", "--to", "2026-01-16", "--plots", "x/*.parquet"],
     "Error: --from 2026-01-15T06:00:00: --pool-days pools whole days, give a date (a midnight, UTC)"),
    (["--pool-days", "--to", "2026-01-16", "--plots", "x/*.parquet"],
     "Error: --pool-days needs --from DAY and --to DAY (--to exclusive)"),
])
def test_cli_pool_days_usage_errors(tmp_path, args, message):
    from typer.testing import CliRunner
    from pipeline import cli as cli_mod
    r = CliRunner().invoke(cli_mod.app, ["run", *args, "--db", str(tmp_path / "x.duckdb")])
    assert r.exit_code == 2
    assert r.stderr.strip() == message


def test_cli_pool_days_exit_code_of_a_real_process(tmp_path):
    r = cli("run", "--pool-days", "--from", "2026-01-15", "--to", "2026-01-16", "--plots", tmp_path / "none/*.parquet",
            "--sites", tmp_path / "sites.csv", "--db", tmp_path / "x.duckdb")
    assert r.returncode == 2
    assert r.stderr.strip() == f"Error: --plots {tmp_path / 'none/*.parquet'}: no file matches this pattern"


def test_pool_days_are_whole_days():
    assert pool.days_of(dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 17)) == (DAY1, dt.date(2026, 1, 17))
    with pytest.raises(InputError, match="midnight"):
        pool.days_of(dt.datetime(2026, 1, 15, 6), dt.datetime(2026, 1, 17))
    with pytest.raises(InputError, match="--to"):
        pool.days_of(dt.datetime(2026, 1, 15), None)


def test_realistic_days_equal_the_one_process_run(tmp_path):
    """Pressure-only plots, refraction and transponder delays: the height model and refractivity
    estimated over the days (each day re-places its plots when the model moves) equal the
    one-process run's."""
    from pipeline import run as run_mod
    from pipeline.settings import RunSettings
    from pipeline.store import ingest
    root = tmp_path / "archive"
    write_daily_archive(root, DAY1, 2, hours_per_day=0.07, n_radars=6, seed=11, realistic=True)
    end = DAY1 + dt.timedelta(days=2)
    # Limits wide enough that this little traffic estimates the globals (they then move between
    # iterations); three iterations of the same solve are enough to compare (and quick).
    wide = {"max_sigma_qnh_hpa": 1e3, "max_sigma_isa_deviation_k": 1e3, "max_sigma_refractivity_n0": 1e4,
            "max_iterations": 3}
    ref_db = tmp_path / "ref.duckdb"
    ingest.ingest(ref_db, [_glob(root)], root / "sites.csv")
    ref = run_mod.run(ref_db, RunSettings(time_from=dt.datetime(2026, 1, 15), time_to=dt.datetime(2026, 1, 17),
                                          **wide))
    db = tmp_path / "pool.duckdb"
    run_id = _pooled(db, root, end=end, settings=RunSettings(**wide))
    globals_sql = "SELECT parameter, value, source FROM height_model WHERE run_id = ? ORDER BY parameter"
    got, want = query(db, globals_sql, [run_id]), query(ref_db, globals_sql, [ref.run_id])
    assert got and [g[0] for g in got] == [w[0] for w in want]
    # In the solve (estimated, or held near the setting by a prior): they move between iterations.
    assert {w[0] for w in want if w[2] in ("estimated", "prior")} >= {"qnh_hpa", "refractivity_n0"}
    for g, w in zip(got, want):
        assert g[2] == w[2] and abs(g[1] - w[1]) < 1e-6, (g, w)
    for g, w in zip(_biases(db, run_id), _biases(ref_db, ref.run_id)):
        assert g[0] == w[0] and g[3] == w[3]
        if w[3]:
            assert abs(g[1] - w[1]) < 1e-6 and abs(g[2] - w[2]) < 1e-3, (g, w)
    for g, w in zip(_clocks(db, run_id), _clocks(ref_db, ref.run_id)):
        assert g[0] == w[0] and abs(g[1] - w[1]) < 1e-6, (g, w)
