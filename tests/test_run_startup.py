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
NOT_IMPORTED = ("pandas", "scipy.sparse", "pyarrow.compute", "pyarrow.csv")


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
