"""Tests of `radalign report` (pipeline.report.page, pipeline.report.data, pipeline.report.figures).

One small simulated store is built per module: 7 radars, a quarter of an hour,
radar R07 given a 30 km coverage so that it has (almost) no overlap and comes
out not estimable.  Run 1 is reported, then a second run (other fragment
length) is made and the latest run is reported again.
"""
from __future__ import annotations

import base64
import io
import re
from pathlib import Path
from types import SimpleNamespace

import duckdb
import numpy as np
import pytest

from pipeline.store import ingest
from pipeline import run
from pipeline.errors import InputError
from pipeline.report import SECTIONS, write_report
from pipeline.report.data import gather
from pipeline.settings import RunSettings
from pipeline.sim import ScenarioConfig, simulate_scenario, write_scenario
from pipeline.store.sqlfiles import sql_root
from pipeline.store.db import connect

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IMG_RE = re.compile(r'<img\b[^>]*\bsrc="([^"]*)"')
DATA_RE = re.compile(r"^data:image/png;base64,([A-Za-z0-9+/=]+)$")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    scenario = simulate_scenario(ScenarioConfig(seed=5, hours=0.25, n_radars=7,
                                                biases={6: {"max_range_m": 30000.0}}))
    paths = write_scenario(scenario, d / "sim")
    db = d / "store.duckdb"
    ingest.ingest(db, [str(paths["plots"])], paths["sites"])
    run1 = run.run(db, RunSettings()).run_id
    first = write_report(db, d / "first.html")
    run2 = run.run(db, RunSettings(fragment_s=120.0)).run_id
    second = write_report(db, d / "out" / "second.html")
    return SimpleNamespace(db=db, dir=d, run1=run1, run2=run2, first=first, second=second,
                           radar_ids=[r.radar_id for r in scenario.radars])


def text(path: Path) -> str:
    return Path(path).read_text(encoding="utf-8")


def section(page: str, key: str) -> str:
    start = page.index(f'<section id="{key}">')
    return page[start:page.index("</section>", start)]


def query(db, sql, params=()):
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql, list(params)).fetchall()
    finally:
        con.close()


def test_files_written_with_every_section(store):
    for path in (store.first, store.second):
        assert path.is_file() and path.stat().st_size > 10_000
        page = text(path)
        assert page.startswith("<!DOCTYPE html>")
        for key, title in SECTIONS:
            assert f"<h2>{title}</h2>" in section(page, key)
    assert [t for _, t in SECTIONS] == ["Summary", "Biases and clock offsets", "Measurement model", "Map",
                                        "Before and after", "Offset field", "History", "Against ADS-B"]
    # network-referenced runs: the ADS-B section says how to get residuals against ADS-B
    assert "not referenced to ADS-B" in section(text(store.first), "adsb")
    assert f"run {store.run1}" in text(store.first) and f"run {store.run2}" in text(store.second)


def test_embedded_images_decode(store):
    from matplotlib import image as mpimg
    try:
        from PIL import Image as pil
    except ImportError:                                     # pragma: no cover - PIL comes with matplotlib
        pil = None
    for path in (store.first, store.second):
        srcs = IMG_RE.findall(text(path))
        assert len(srcs) >= 6
        for src in srcs:
            m = DATA_RE.match(src)
            assert m, src[:60]
            raw = base64.b64decode(m.group(1), validate=True)
            assert raw.startswith(PNG_SIGNATURE)
            img = mpimg.imread(io.BytesIO(raw), format="png")
            assert img.ndim == 3 and 880 <= img.shape[1] <= 1000 and img.shape[0] >= 200
            if pil is not None:
                with pil.open(io.BytesIO(raw)) as im:
                    im.verify()
                    assert im.format == "PNG"


def test_self_contained(store):
    for path in (store.first, store.second):
        page = text(path)
        assert "http://" not in page and "https://" not in page
        assert not re.search(r"<script\b", page, re.I)
        assert not re.search(r"<link\b", page, re.I)
        assert not re.search(r"<iframe\b|<object\b|<embed\b|@import|url\(", page, re.I)
        for src in re.findall(r'\bsrc="([^"]*)"', page):
            assert src.startswith("data:image/png;base64,")
        for href in re.findall(r'\bhref="([^"]*)"', page):
            assert href.startswith("#")


def test_bias_table_lists_every_radar_and_marks_not_estimable(store):
    page = section(text(store.first), "biases")
    table = page[page.index("<table>"):page.index("</table>")]
    for rid in store.radar_ids:
        assert f'<td class="l">{rid}</td>' in table
    ne = query(store.db, "SELECT radar_id, reason FROM radar_bias WHERE run_id = ? AND NOT estimable",
               [store.run1])
    assert [r[0] for r in ne] == ["R07"]            # the scenario's isolated radar
    for rid, reason in ne:
        row = re.search(rf'<tr class="ne"><td class="l">{rid}</td>.*?</tr>', table).group(0)
        assert "NOT estimable" in row and "not estimable: " in row
        assert reason.replace("<", "&lt;") in row
    # estimable radars show a value with its standard error
    est = query(store.db, "SELECT radar_id, azimuth_bias_deg FROM radar_bias WHERE run_id = ? AND estimable",
                [store.run1])
    for rid, az in est:
        row = re.search(rf'<tr><td class="l">{rid}</td>.*?</tr>', table).group(0)
        assert f"{az:+.5f} ± " in row


def test_summary_counts_reasons_and_warnings(store):
    page = section(text(store.first), "summary")
    for reason, n in query(store.db, "SELECT reason, count(*) FROM fragment WHERE run_id = ? AND NOT used "
                                     "GROUP BY reason", [store.run1]):
        assert f"<td class=\"l\">{reason}</td><td>{n:,}</td>" in page
    for reason, in query(store.db, "SELECT DISTINCT reason FROM fragment_radar WHERE run_id = ? AND NOT used",
                         [store.run1]):
        assert reason in page
    n_it = query(store.db, "SELECT count(*) FROM run_iterations WHERE run_id = ?", [store.run1])[0][0]
    assert page.count("<tr><td>") >= n_it
    assert "Warnings" in page and "Radar R07: biases not estimable" in page
    assert "plots.parquet" in page                   # inputs: the ingested file
    assert "fragment_s" in page and "min_fragments_per_radar" in page       # settings


def test_history_appears_with_a_second_run(store):
    first = section(text(store.first), "history")
    assert "<img" not in first and "Only one successful run" in first
    second = section(text(store.second), "history")
    assert second.count("<img") == 1
    assert f"{store.run1}, {store.run2}" in second


def test_report_of_a_given_run(store, tmp_path):
    out = write_report(store.db, tmp_path / "r1.html", run_id=store.run1)
    page = text(out)
    assert f"radar calibration, run {store.run1}" in page
    assert "<img" not in section(page, "history")    # history stops at the reported run


def test_unknown_run_is_an_input_error(store, tmp_path):
    out = tmp_path / "nope.html"
    with pytest.raises(InputError, match="no run 999"):
        write_report(store.db, out, run_id=999)
    assert not out.exists()
    with pytest.raises(InputError):
        write_report(tmp_path / "missing.duckdb", out)


def test_offset_field_and_tracks_are_consistent(store):
    """observed (raw plots) - predicted (biases) = residual (final table), up to the non-linearity,
    which checks the sign of the correction; and correcting pulls the radars' tracks together."""
    con = connect(store.db, read_only=True)
    try:
        d = gather(con, store.run1)
    finally:
        con.close()
    p = d.pair
    assert p is not None and p["n_fragments"] >= 20
    ok = np.isfinite(p["d_raw_m"])
    assert ok.mean() > 0.99
    rms = lambda x: float(np.sqrt(np.mean(x * x)))  # noqa: E731
    assert rms(p["d_raw_m"][ok]) > 500.0                      # big biases: offsets of km
    assert rms(p["d_raw_m"][ok] - p["d_pred_m"][ok] - p["residual_m"][ok]) < 5.0
    assert rms(p["residual_m"][ok]) < 0.1 * rms(p["d_raw_m"][ok])
    assert 1 <= len(d.samples) <= 3
    for smp in d.samples:
        assert len(smp["tracks"]) >= 2
        a = np.radians(smp["heading_deg"])
        spread = {}
        for kind in ("raw", "cor"):         # cross-track position of each radar's track
            cross = [np.mean(t[f"n_{kind}"] * np.sin(a) - t[f"e_{kind}"] * np.cos(a)) for t in smp["tracks"]]
            spread[kind] = float(np.ptp(cross))
        assert spread["cor"] < spread["raw"]
        assert spread["cor"] < 300.0


def test_cli_report(store, tmp_path):
    from typer.testing import CliRunner
    from pipeline.cli import app
    out = tmp_path / "cli.html"
    res = CliRunner().invoke(app, ["report", "--db", str(store.db), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.is_file()
    res = CliRunner().invoke(app, ["report", "--db", str(store.db), "--out", str(out), "--run", "999"])
    assert res.exit_code == 2


def test_report_queries_live_in_sql_files():
    files = sorted((sql_root() / "report").glob("*.sql"))
    assert len(files) >= 10
    for f in files:
        head = f.read_text(encoding="utf-8").lstrip()
        assert head.startswith("-- Produces:"), f.name
    pkg = Path(__file__).resolve().parents[2] / "pipeline" / "report"
    for name in ("page.py", "data.py", "figures.py"):
        src = (pkg / name).read_text(encoding="utf-8")
        assert not re.search(r"\bSELECT\b|\bFROM\s+\w+\s+WHERE\b", src), name
