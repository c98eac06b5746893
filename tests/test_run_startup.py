"""What a run costs outside its numeric stages: the modules `radalign run` imports, the result
tables' label columns, pyarrow without pandas."""
from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

from conftest import simulated_store
from pipeline import results

# Imported by nothing a plain run does (a tenth to half a second of CPU each at start-up).
NOT_IMPORTED = ("pandas", "scipy.sparse", "scipy.special", "pyarrow.compute", "pyarrow.csv")


@pytest.fixture(scope="module")
def small_store(tmp_path_factory):
    return simulated_store(tmp_path_factory.mktemp("small"), {"seed": 2, "n_radars": 6, "hours": 0.25})


@pytest.mark.parametrize("names", [["R01", "R02", "R03"], ["R1", "Ünï", "radar-10", ""], [None, "not straight", "x"],
                                   [None], [""], []])
def test_labels_equal_the_python_strings(names):
    rng = np.random.default_rng(1)
    index = rng.integers(0, len(names), 5000) if names else np.zeros(0, np.int64)
    got = results._labels(names, index)
    got.validate(full=True)
    assert got.type == pa.string()
    assert got.to_pylist() == [names[i] for i in index]


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_pyarrow_without_pandas_still_converts_and_to_pandas_still_works():
    """After keep_pandas_out, Arrow conversions import no pandas, and to_pandas() imports it then."""
    proc = _python(
        "import sys, numpy as np, pyarrow as pa\n"
        "from pipeline.results import keep_pandas_out\n"
        "keep_pandas_out()\n"
        "t = pa.table({'x': pa.array(np.arange(3)), 's': pa.array(['a', None, 'c']),\n"
        "              't': pa.array(np.array(['2026-01-01'], 'datetime64[us]').repeat(3))})\n"
        "assert 'pandas' not in sys.modules\n"
        "df = t.to_pandas()\n"
        "assert 'pandas' in sys.modules and list(df['x']) == [0, 1, 2] and df['s'][2] == 'c'\n")
    assert proc.returncode == 0, proc.stderr


def test_a_run_imports_none_of_the_unused_modules(small_store, tmp_path):
    db = tmp_path / "run.duckdb"
    shutil.copy(small_store, db)
    proc = _python(
        "import atexit, sys\n"
        f"atexit.register(lambda: print('LOADED', [m for m in {NOT_IMPORTED!r} if m in sys.modules]))\n"
        f"sys.argv = ['radalign', 'run', '--db', {str(db)!r}]\n"
        "from pipeline.cli import main\n"
        "main()\n")
    assert proc.returncode == 0, proc.stderr
    assert "LOADED []" in proc.stdout, proc.stdout[-500:]
    assert "success" in proc.stdout


def test_a_job_opens_the_store_three_times(small_store, tmp_path, monkeypatch):
    """Recording the run, computing (read-only), and one finishing connection that writes the
    results, reads the summary and checks and stores the alerts against the previous run."""
    from pipeline.jobs import workflow
    from pipeline.store import db as db_mod
    db = tmp_path / "job.duckdb"
    shutil.copy(small_store, db)
    opened = []
    real = db_mod._open_retrying

    def counted(path, read_only, config, wait_s):
        opened.append("read" if read_only else "write")
        return real(path, read_only, config, wait_s)
    monkeypatch.setattr(db_mod, "_open_retrying", counted)
    first = workflow.run_job(None, db=db, log=lambda s: None)
    assert opened == ["write", "read", "write"]
    assert f"run {first.run_id}: success" in first.summary and first.alerts == []
    opened.clear()
    lines = []
    second = workflow.run_job(None, db=db, log=lines.append)
    assert opened == ["write", "read", "write"]
    # the same plots again: compared with the first run, no alert
    assert f"alerts: run {second.run_id} against run {first.run_id}: 0 alert(s)" in lines
    assert second.alerts == []
    assert f"run {second.run_id}: success" in second.summary


def _aircraft_offsets_reference(ids, off, sig, f_aircraft, f_used):
    """aircraft_range_offset's rows as the per-aircraft Python loop made them (before numpy strings)."""
    keys = np.array([str(v) if v is not None else "" for v in f_aircraft], dtype=object)
    used = keys[f_used] if len(f_aircraft) else keys
    uniq, counts = np.unique(used, return_counts=True) if len(used) else (np.zeros(0, object), np.zeros(0, int))
    n_frag = dict(zip(uniq, counts))
    return [{"aircraft_id": str(i), "range_offset_m": float(o), "range_offset_sigma_m": None if np.isnan(s) else s,
             "n_fragments": int(n_frag.get(str(i), 0))}
            for i, o, s in zip(ids, off, sig) if not str(i).startswith("#")]


@pytest.mark.parametrize("n_fragments", [0, 1, 400])
def test_aircraft_offset_table_equals_the_python_loop(n_fragments):
    from types import SimpleNamespace
    rng = np.random.default_rng(n_fragments)
    ids = np.array(["4CA1F2", "#3", "ABC", "40621D", "#10", "None", "Ä1"], dtype=object)
    pool = np.array(list(ids[[0, 2, 3, 5, 6]]) + ["NOTSOLVED", None], dtype=object)
    f_aircraft = pool[rng.integers(0, len(pool), n_fragments)] if n_fragments else np.zeros(0, object)
    f_used = rng.random(n_fragments) < 0.7
    off, sig = rng.normal(0, 30, len(ids)), np.where(rng.random(len(ids)) < 0.3, np.nan, 2.0)
    out = SimpleNamespace(increment=SimpleNamespace(aircraft_ids=ids, aircraft_offset_m=off, aircraft_sigma_m=sig),
                          alignment=SimpleNamespace(f_aircraft=f_aircraft, f_used=f_used, n_fragments=n_fragments))
    table = results.aircraft_offset_table(5, out)
    assert table.column("run_id").to_pylist() == [5] * 5
    assert table.drop_columns(["run_id"]).to_pylist() == _aircraft_offsets_reference(ids, off, sig, f_aircraft, f_used)
    assert sum(table.column("n_fragments").to_pylist()) == sum(
        1 for a, u in zip(f_aircraft, f_used) if u and a in set(ids[[0, 2, 3, 5, 6]]))


def test_pipeline_run_leaves_the_computation_to_its_import_thread():
    """pipeline.run imports none of numpy, pyarrow or the estimate modules itself (a run imports them on
    a thread while DuckDB records it), and still gives calibrate and its helpers by name."""
    proc = _python(
        "import sys\n"
        "import pipeline.run as run_mod, pipeline.api, pipeline.jobs.workflow\n"
        "heavy = [m for m in ('numpy', 'pyarrow', 'pipeline.calibration', 'pipeline.results') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "from pipeline.run import calibrate, measured_network, StorePlots\n"
        "import pipeline.calibration as cal\n"
        "assert (calibrate, measured_network, StorePlots) == (cal.calibrate, cal.measured_network, cal.StorePlots)\n"
        "try:\n"
        "    run_mod.no_such_name\n"
        "except AttributeError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('no AttributeError')\n")
    assert proc.returncode == 0, proc.stderr
