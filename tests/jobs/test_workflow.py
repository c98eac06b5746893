"""Workflow files, jobs (ingest -> run -> alerts -> export), history, alerts, precedence."""
from __future__ import annotations

import datetime as dt
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pyarrow.parquet as pq
import pytest

from pipeline.jobs import alerts
from pipeline import sim as simulate
from pipeline.jobs import workflow as wf
from pipeline.errors import InputError
from pipeline.settings import RunSettings
from conftest import query, cli, RADALIGN

ROOT = Path(__file__).resolve().parents[2]
WORKFLOWS = ROOT / "workflows"
DAY1, DAY2 = dt.date(2026, 1, 15), dt.date(2026, 1, 16)
# A small network: each "day" is 0.3 h of traffic, a run takes well under a second.
SMALL = dict(seed=3, n_radars=6, hours=0.3, n_aircraft_concurrent=60)
CHANGED = "R03"
STEP_DEG = 0.5


def simulate_day(folder: Path, day: dt.date, biases=None):
    """Plots of one simulated day in ``folder/archive/<day>/plots.parquet`` (sites in ``folder``)."""
    out = folder / "archive" / day.isoformat()
    start = dt.datetime(day.year, day.month, day.day, 6, 0, tzinfo=dt.timezone.utc)
    scenario = simulate.simulate(out, start_time=start, biases=biases, **SMALL)
    shutil.copy(out / "sites.csv", folder / "sites.csv")
    (out / "sites.csv").unlink()
    (out / "truth.json").rename(folder / f"truth-{day.isoformat()}.json")
    return scenario




def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------ shipped files

def test_shipped_nightly_workflow_loads():
    w = wf.load_workflow(WORKFLOWS / "nightly.toml")
    assert w.name == "nightly"
    assert w.plots == ["archive/{date}/*.parquet"]
    assert w.date == "yesterday"
    assert w.export_dir == "exports/{date}" and w.report == "reports/{date}.html"
    assert (w.alerts.azimuth_deg, w.alerts.range_m, w.alerts.time_offset_s) == (0.01, 10.0, 0.02)
    s = wf.merge_settings(w, workflow_date=wf.resolve_date(w.date))
    yesterday = dt.datetime.now(dt.timezone.utc).date() - dt.timedelta(days=1)
    assert s.time_from == dt.datetime.combine(yesterday, dt.time())
    assert s.time_to - s.time_from == dt.timedelta(days=1)


def test_shipped_paper_workflow_loads():
    w = wf.load_workflow(WORKFLOWS / "paper-2014.toml")
    s = wf.merge_settings(w)
    assert s.estimator == "paper"
    assert s.fragment_s == 150.0
    assert s.max_iterations == 3
    assert not s.estimate_range_gain
    assert s.time_from is None and s.time_to is None       # the whole recording
    assert w.alerts.enabled is False


def test_paper_workflow_runs_the_paper_estimator(tmp_path):
    """The shipped paper-2014.toml, on a small simulated case in its expected place."""
    shutil.copy(WORKFLOWS / "paper-2014.toml", tmp_path / "paper-2014.toml")
    simulate.simulate(tmp_path / "paper-2014", **SMALL)
    out = wf.run_job(tmp_path / "paper-2014.toml", log=lambda s: None)
    db = tmp_path / "paper-2014" / "radalign.duckdb"
    assert Path(out.db_path) == db
    status, settings_json = query(db, "SELECT status, settings_json FROM runs WHERE run_id = ?", [out.run_id])[0]
    assert status == "success"
    assert json.loads(settings_json)["estimator"] == "paper"
    truth = {r["radar_id"]: r for r in json.loads((tmp_path / "paper-2014" / "truth.json").read_text())["radars"]}
    rows = query(db, "SELECT radar_id, azimuth_bias_deg, range_bias_m FROM radar_bias WHERE run_id = ? "
                     "AND estimable", [out.run_id])
    assert len(rows) >= 5
    for rid, az, rg in rows:
        assert abs(az - truth[rid]["azimuth_bias_deg"]) < 0.05
        assert abs(rg - truth[rid]["range_bias_m"]) < 100
    assert (db.parent / "exports" / f"run{out.run_id}_radar_bias.csv").is_file()
    assert out.alerts == []


# ------------------------------------------------------------ validation

@pytest.mark.parametrize("text, words", [
    ("[job]\nname = 'x'\n[bogus]\na = 1\n", ["[bogus]", "unknown section"]),
    ("[job]\nnmae = 'x'\n", ["nmae", "[job]"]),
    ("[inputs]\nplot = ['a/*.parquet']\n", ["plot", "[inputs]"]),
    ("[inputs]\nplots = [1, 2]\n", ["[inputs] plots"]),
    ("[inputs]\ndate = 'tomorrow-ish'\n", ["[inputs] date", "tomorrow-ish"]),
    ("[settings]\nfragment_seconds = 150\n", ["[settings]", "fragment_seconds"]),
    ("[settings]\nmax_iterations = 'ten'\n", ["[settings]", "max_iterations", "integer"]),
    ("[settings]\nestimator = 'magic'\n", ["estimator", "magic"]),
    ("[outputs]\nexport = 'x'\n", ["export", "[outputs]"]),
    ("[outputs]\nexport_dir = 5\n", ["[outputs] export_dir"]),
    ("[alerts]\nazimuth = 0.1\n", ["[alerts]", "azimuth"]),
    ("[alerts]\nrange_m = -1\n", ["[alerts]", "range_m", "> 0"]),
    ("[alerts]\nfail_on_alert = 'yes'\n", ["[alerts]", "fail_on_alert"]),
    ("[inputs]\nplots = ['archive/{day}/*.parquet']\n", ["[inputs] plots", "{day}"]),
    ("settings = 3\n", ["settings", "section"]),
    ("[job\nname = 'x'\n", ["not valid TOML"]),
])
def test_workflow_errors_name_the_key(tmp_path, text, words):
    path = write(tmp_path / "bad.toml", text)
    with pytest.raises(InputError) as err:
        wf.load_workflow(path)
    message = str(err.value)
    assert "bad.toml" in message
    for word in words:
        assert word in message


def test_missing_workflow_file_and_missing_date(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        wf.load_workflow(tmp_path / "nope.toml")
    path = write(tmp_path / "w.toml", "[inputs]\nplots = ['archive/{date}/*.parquet']\n")
    with pytest.raises(InputError, match=r"\[inputs\] plots.*no date is given"):
        wf.run_job(path, db=tmp_path / "x.duckdb", log=lambda s: None)


def test_no_archive_for_the_date_is_a_clear_error(tmp_path):
    write(tmp_path / "w.toml", "[inputs]\nplots = ['archive/{date}/*.parquet']\n")
    res = cli("run", "--workflow", tmp_path / "w.toml", "--date", "2026-02-01")
    assert res.returncode == 2
    assert "[inputs] plots" in res.stderr and "archive/2026-02-01" in res.stderr
    assert "Traceback" not in res.stderr


def test_placeholders_and_dates():
    d = dt.date(2026, 1, 5)
    assert wf.expand_placeholders("a/{date}/b{date:%Y%m%d}.asterix", d, "x") == "a/2026-01-05/b20260105.asterix"
    assert wf.resolve_date("2026-01-05") == d
    assert wf.resolve_date(d) == d
    today = dt.datetime.now(dt.timezone.utc).date()
    assert wf.resolve_date("today") == today
    assert wf.resolve_date("Yesterday") == today - dt.timedelta(days=1)
    assert wf.day_window(d) == {"time_from": dt.datetime(2026, 1, 5), "time_to": dt.datetime(2026, 1, 6)}


# ------------------------------------------------------------ precedence

def test_settings_precedence_cli_over_workflow_over_defaults(tmp_path):
    path = write(tmp_path / "w.toml", "[inputs]\ndate = 2026-01-15\n"
                                      "[settings]\nestimator = 'paper'\nmax_iterations = 4\nhuber_k = 3.0\n")
    w = wf.load_workflow(path)
    defaults = RunSettings()
    wdate = wf.resolve_date(w.date)
    # defaults only
    assert wf.merge_settings(None) == defaults
    # workflow over defaults (its date sets the window)
    s = wf.merge_settings(w, workflow_date=wdate)
    assert (s.estimator, s.max_iterations, s.huber_k) == ("paper", 4, 3.0)
    assert s.fragment_s == defaults.fragment_s
    assert (s.time_from, s.time_to) == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 16))
    # command line over workflow: options and --date
    s = wf.merge_settings(w, {"estimator": "robust", "time_to": dt.datetime(2026, 1, 15, 12)},
                          cli_date=None, workflow_date=wdate)
    assert (s.estimator, s.max_iterations) == ("robust", 4)
    assert (s.time_from, s.time_to) == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 15, 12))
    s = wf.merge_settings(w, {}, cli_date=dt.date(2026, 1, 20), workflow_date=wdate)
    assert (s.time_from, s.time_to) == (dt.datetime(2026, 1, 20), dt.datetime(2026, 1, 21))
    # an explicit window in the workflow's [settings] wins over its own date
    w2 = wf.load_workflow(write(tmp_path / "w2.toml", "[inputs]\ndate = '2026-01-15'\n[settings]\n"
                                                       "time_from = 2026-01-15T06:00:00Z\n"))
    s = wf.merge_settings(w2, workflow_date=wf.resolve_date(w2.date))
    assert (s.time_from, s.time_to) == (dt.datetime(2026, 1, 15, 6), dt.datetime(2026, 1, 16))


def test_settings_precedence_end_to_end(tmp_path):
    """CLI option > workflow file > defaults, as recorded in the runs table by real runs."""
    simulate_day(tmp_path, DAY1)
    write(tmp_path / "w.toml", "[job]\ndatabase = 'w.duckdb'\n"
                               "[inputs]\nplots = ['archive/{date}/*.parquet']\nsites = 'sites.csv'\n"
                               "date = 2026-01-15\n"
                               "[settings]\nestimator = 'paper'\nmax_iterations = 4\n"
                               "[alerts]\nfail_on_alert = true\n")
    res = cli("run", "--workflow", tmp_path / "w.toml")
    assert res.returncode == 0, res.stderr
    res = cli("run", "--workflow", tmp_path / "w.toml", "--estimator", "robust", "--to", "2026-01-15T06:12:00Z",
              "--no-fail-on-alert")
    assert res.returncode == 0, res.stderr
    other = tmp_path / "cli.duckdb"
    shutil.copy(tmp_path / "w.duckdb", other)
    res = cli("run", "--workflow", tmp_path / "w.toml", "--db", other, "--max-iterations", "2",
              "--no-fail-on-alert")
    assert res.returncode == 0, res.stderr
    runs = query(tmp_path / "w.duckdb", "SELECT run_id, settings_json, time_from, time_to, workflow FROM runs "
                                        "ORDER BY run_id")
    assert len(runs) == 2
    s1, s2 = (json.loads(r[1]) for r in runs)
    defaults = RunSettings()
    assert (s1["estimator"], s1["max_iterations"], s1["fragment_s"]) == ("paper", 4, defaults.fragment_s)
    assert (s2["estimator"], s2["max_iterations"]) == ("robust", 4)
    assert runs[0][2:4] == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 16))
    assert runs[1][2:4] == (dt.datetime(2026, 1, 15), dt.datetime(2026, 1, 15, 6, 12))
    assert runs[0][4] == str((tmp_path / "w.toml").resolve())
    # --db wins over [job] database: the third run went to the copy only
    third = query(other, "SELECT run_id, settings_json FROM runs ORDER BY run_id")
    assert [r[0] for r in third] == [1, 2, 3]
    s3 = json.loads(third[2][1])
    assert (s3["estimator"], s3["max_iterations"]) == ("paper", 2)


# ------------------------------------------------------------ the nightly job, two days

@pytest.fixture(scope="module")
def nightly(tmp_path_factory):
    """The shipped nightly.toml run for two simulated days into one database; on day
    two one radar's azimuth bias moved by STEP_DEG."""
    folder = tmp_path_factory.mktemp("nightly")
    shutil.copy(WORKFLOWS / "nightly.toml", folder / "nightly.toml")
    day1 = simulate_day(folder, DAY1)
    index = [r.radar_id for r in day1.radars].index(CHANGED)
    bias1 = day1.radars[index].azimuth_bias_deg
    simulate_day(folder, DAY2, biases={CHANGED: {"azimuth_bias_deg": bias1 + STEP_DEG}})
    results = []
    for day in (DAY1, DAY2):
        res = cli("run", "--workflow", folder / "nightly.toml", "--date", day.isoformat(), cwd=folder)
        results.append(res)
    return folder, results, bias1


def test_nightly_runs_both_days(nightly):
    folder, results, _ = nightly
    for res in results:
        assert res.returncode == 0, res.stderr
    db = folder / "radalign.duckdb"
    runs = query(db, "SELECT run_id, status, time_from, time_to, workflow, input_files_json, settings_json "
                     "FROM runs ORDER BY run_id")
    assert [r[:2] for r in runs] == [(1, "success"), (2, "success")]
    for (run_id, _, t0, t1, workflow, inputs, settings), day in zip(runs, (DAY1, DAY2)):
        assert (t0, t1) == (dt.datetime.combine(day, dt.time()), dt.datetime.combine(day + dt.timedelta(1), dt.time()))
        assert workflow.endswith("nightly.toml")
        assert json.loads(inputs) == [str((folder / "archive" / day.isoformat() / "plots.parquet").resolve())]
        assert json.loads(settings)["time_from"] == t0.isoformat()


def test_nightly_reads_only_its_day(nightly):
    folder, _, _ = nightly
    db = folder / "radalign.duckdb"
    # The database holds both days; each run's fragments lie inside its own day.
    days = query(db, "SELECT count(DISTINCT CAST(time AS DATE)) FROM plots")[0][0]
    assert days == 2
    for run_id, day in ((1, DAY1), (2, DAY2)):
        lo, hi = query(db, "SELECT min(start_time), max(end_time) FROM fragment WHERE run_id = ?", [run_id])[0]
        assert lo.date() == day and hi.date() == day
    n1, n2 = (r[0] for r in query(db, "SELECT n_plots FROM runs ORDER BY run_id"))
    n_day2 = query(db, "SELECT count(*) FROM plots WHERE time >= ? AND time < ?",
                   [dt.datetime(2026, 1, 16), dt.datetime(2026, 1, 17)])[0][0]
    assert 0 < n2 <= n_day2
    assert n1 == n2          # the same simulated traffic, not both days at once


def test_nightly_alert_for_the_changed_radar_only(nightly):
    folder, results, bias1 = nightly
    db = folder / "radalign.duckdb"
    assert "ALERT" not in results[0].stdout
    rows = query(db, "SELECT run_id, radar_id, kind, previous_value, value, change, threshold, message, raised_at "
                     "FROM alerts ORDER BY run_id, radar_id, kind")
    assert len(rows) == 1, rows
    run_id, radar, kind, prev, value, change, threshold, message, raised_at = rows[0]
    assert (run_id, radar, kind, threshold) == (2, CHANGED, "azimuth_bias", 0.01)
    assert abs(prev - bias1) < 0.02
    assert abs(change - STEP_DEG) < 0.02 and abs(value - prev - change) < 1e-12
    assert CHANGED in message and "azimuth bias" in message
    assert raised_at is not None
    alert_lines = [l for l in results[1].stdout.splitlines() if l.startswith("ALERT")]
    assert len(alert_lines) == 1 and CHANGED in alert_lines[0]


def test_nightly_history(nightly):
    folder, _, bias1 = nightly
    res = cli("history", "--db", folder / "radalign.duckdb")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert "azimuth_bias_deg" in lines[0] and "time_offset_s" in lines[0]
    assert lines[-1] == "(12 rows)"          # 6 radars x 2 runs
    res = cli("history", "--db", folder / "radalign.duckdb", "--radar", CHANGED, "--format", "json")
    assert res.returncode == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [r["run_id"] for r in rows] == [1, 2]
    assert all(r["radar_id"] == CHANGED for r in rows)
    assert rows[0]["azimuth_change_deg"] is None
    assert abs(rows[1]["azimuth_change_deg"] - STEP_DEG) < 0.02
    assert abs(rows[0]["azimuth_bias_deg"] - bias1) < 0.02
    assert rows[1]["time_offset_s"] is not None
    # the view the history is built on
    n = query(folder / "radalign.duckdb", "SELECT count(*) FROM radar_bias_history")[0][0]
    assert n == 12


def test_nightly_outputs(nightly):
    folder, results, _ = nightly
    for run_id, day in ((1, DAY1), (2, DAY2)):
        out = folder / "exports" / day.isoformat()
        bias = pq.read_table(out / f"run{run_id}_radar_bias.parquet")
        assert set(bias.column("run_id").to_pylist()) == {run_id}
        assert bias.num_rows == 6
        assert (out / f"run{run_id}_radar_bias.csv").read_text().startswith('"run_id"')
        assert (out / f"run{run_id}_radar_time_offset.parquet").is_file()
        if importlib.util.find_spec("pipeline.report.page") is not None:
            assert (folder / "reports" / f"{day.isoformat()}.html").is_file()
    alerts2 = pq.read_table(folder / "exports" / DAY2.isoformat() / "run2_alerts.parquet")
    assert alerts2.column("radar_id").to_pylist() == [CHANGED]


def test_fail_on_alert_exits_1(nightly, tmp_path):
    """--fail-on-alert (or [alerts] fail_on_alert) makes a job with alerts exit 1; the flag wins."""
    folder, _, _ = nightly
    db = tmp_path / "copy.duckdb"
    shutil.copy(folder / "radalign.duckdb", db)
    # The shipped file without the HTML report (slow, and tested elsewhere), and a strict variant.
    text = "\n".join(l for l in (folder / "nightly.toml").read_text().splitlines() if not l.startswith("report"))
    lenient, strict = folder / "lenient.toml", folder / "strict.toml"
    lenient.write_text(text)
    strict.write_text(text.replace("fail_on_alert = false", "fail_on_alert = true"))

    def job(path, day, *flags):
        res = cli("run", "--workflow", path, "--date", day.isoformat(), "--db", db, *flags)
        assert "Traceback" not in res.stderr
        return res.returncode, [l for l in res.stdout.splitlines() if l.startswith("ALERT")], res.stderr

    # Day one again after day two: the changed radar moves back -> an alert.
    code, lines, err = job(lenient, DAY1, "--fail-on-alert")
    assert code == 1 and len(lines) == 1 and CHANGED in lines[0] and "alert" in err
    code, lines, _ = job(strict, DAY2, "--no-fail-on-alert")
    assert code == 0 and len(lines) == 1 and CHANGED in lines[0]
    code, lines, _ = job(strict, DAY1)
    assert code == 1 and len(lines) == 1
    code, lines, _ = job(strict, DAY1)         # the same day again: nothing moved
    assert code == 0 and lines == []
    statuses = query(db, "SELECT status FROM runs WHERE run_id > 2 ORDER BY run_id")
    assert statuses == [("success",)] * 4      # an alert does not fail the run itself
    assert query(db, "SELECT run_id FROM alerts ORDER BY run_id") == [(2,), (3,), (4,), (5,)]


# ------------------------------------------------------------ alerts, unit level

def _row(**kw):
    base = dict(radar_id="R01", prev_estimable=True, cur_estimable=True, cur_reason=None,
                prev_azimuth_bias_deg=1.0, cur_azimuth_bias_deg=1.0, prev_azimuth_bias_sigma_deg=0.001,
                cur_azimuth_bias_sigma_deg=0.001, prev_range_bias_m=10.0, cur_range_bias_m=10.0,
                prev_range_bias_sigma_m=1.0, cur_range_bias_sigma_m=1.0, prev_range_gain=None,
                cur_range_gain=None, prev_range_gain_sigma=None, cur_range_gain_sigma=None,
                prev_time_estimable=True, cur_time_estimable=True, cur_time_reason=None,
                prev_time_offset_s=0.1, cur_time_offset_s=0.1, prev_time_offset_sigma_s=0.001,
                cur_time_offset_sigma_s=0.001)
    base.update(kw)
    return base


def test_alert_rules():
    th = alerts.Thresholds()
    assert alerts.compare(2, 1, [_row()], th) == []
    # Clock offsets are compared between radars: two steady companions fix the gauge.
    steady = [_row(radar_id="R02"), _row(radar_id="R03")]
    found = alerts.compare(2, 1, [_row(cur_range_bias_m=25.0, cur_time_offset_s=0.05), *steady], th)
    assert [(a.kind, a.change, a.threshold) for a in found] == [("range_bias", 15.0, 10.0),
                                                                 ("time_offset", pytest.approx(-0.05), 0.02)]
    found = alerts.compare(2, 1, [_row(cur_estimable=False, cur_reason="too few fragments",
                                       cur_azimuth_bias_deg=None, cur_time_estimable=False)], th)
    assert [a.kind for a in found] == ["not_estimable", "time_offset_not_estimable"]
    assert "too few fragments" in found[0].message and found[0].value is None
    # not estimable before: nothing to compare; a new radar: nothing either
    assert alerts.compare(2, 1, [_row(prev_estimable=False, cur_azimuth_bias_deg=9.0)], th) == []
    assert alerts.compare(2, 1, [_row(prev_estimable=None, prev_time_estimable=None)], th) == []
    # min_sigmas: a change within the noise raises nothing
    noisy = _row(cur_range_bias_m=25.0, prev_range_bias_sigma_m=8.0, cur_range_bias_sigma_m=8.0)
    assert alerts.compare(2, 1, [noisy], alerts.Thresholds(min_sigmas=3.0)) == []
    assert len(alerts.compare(2, 1, [noisy], alerts.Thresholds(min_sigmas=1.0))) == 1
    # disabled rule
    quiet = alerts.Thresholds(not_estimable=False)
    assert alerts.compare(2, 1, [_row(cur_estimable=False, cur_time_estimable=False)], quiet) == []
