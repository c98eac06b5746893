"""CAT063 export: written by libasterix, read back by an independent decoder.

The decoder is pyasteryx (a separate code base from libasterix) with a CAT063
edition 1.6 specification written here from the EUROCONTROL document (Part
10, Category 063: UAP and item layouts); pyasteryx bundles none.  libasterix
encodes from its own generated specification, so an agreement checks both
readings of the standard against each other.
"""
from __future__ import annotations

import datetime as dt
import json
import shutil

import numpy as np
import pytest

from conftest import cli, query, simulated_run_store
from pipeline.jobs import export as export_mod
from pipeline.settings import RunSettings
from pipeline.store.db import connect

SMALL = dict(seed=7, n_radars=5, hours=0.3, n_aircraft_concurrent=60)
START = dt.datetime(2026, 1, 15, 6, 0, tzinfo=dt.timezone.utc)
NM = 1852.0


def cat063_decoder():
    """pyasteryx with a CAT063 1.6 specification (the items radalign writes in full)."""
    from pyasteryx import Decoder, SpecRegistry
    from pyasteryx.spec import CategorySpec, ExtentSpec, FieldSpec, ItemSpec

    def fixed(iid, length, *fields):
        return ItemSpec(item_id=iid, name=iid, fmt="fixed", length=length, fields=tuple(fields))

    items = {
        "I063/010": fixed("I063/010", 2, FieldSpec("SAC", 16, 9), FieldSpec("SIC", 8, 1)),
        "I063/015": fixed("I063/015", 1, FieldSpec("SI", 8, 1)),
        "I063/030": fixed("I063/030", 3, FieldSpec("ToM", 24, 1, scale=1 / 128)),
        "I063/050": fixed("I063/050", 2, FieldSpec("SAC", 16, 9), FieldSpec("SIC", 8, 1)),
        "I063/060": ItemSpec(item_id="I063/060", name="status", fmt="extended", parts=(
            ExtentSpec(1, (FieldSpec("CON", 8, 7), FieldSpec("PSR", 6, 6), FieldSpec("SSR", 5, 5),
                           FieldSpec("MDS", 4, 4), FieldSpec("ADS", 3, 3), FieldSpec("MLT", 2, 2))),
            ExtentSpec(1, (FieldSpec("OPS", 8, 8), FieldSpec("ODP", 7, 7), FieldSpec("OXT", 6, 6),
                           FieldSpec("MSC", 5, 5), FieldSpec("TSV", 4, 4), FieldSpec("NPW", 3, 3))))),
        "I063/070": fixed("I063/070", 2, FieldSpec("TSB", 16, 1, signed=True)),
        "I063/080": fixed("I063/080", 4, FieldSpec("SRG", 32, 17, signed=True, scale=1e-5),
                          FieldSpec("SRB", 16, 1, signed=True, scale=1 / 128)),
        "I063/081": fixed("I063/081", 2, FieldSpec("SAB", 16, 1, signed=True, scale=360 / 65536)),
        "I063/090": fixed("I063/090", 4, FieldSpec("PRG", 32, 17, signed=True), FieldSpec("PRB", 16, 1, signed=True)),
        "I063/091": fixed("I063/091", 2, FieldSpec("PAB", 16, 1, signed=True)),
        "I063/092": fixed("I063/092", 2, FieldSpec("PEB", 16, 1, signed=True)),
        "I063/RE": ItemSpec(item_id="I063/RE", name="RE", fmt="explicit"),
        "I063/SP": ItemSpec(item_id="I063/SP", name="SP", fmt="explicit"),
    }
    uap = ("I063/010", "I063/015", "I063/030", "I063/050", "I063/060", "I063/070", "I063/080",
           "I063/081", "I063/090", "I063/091", "I063/092", None, "I063/RE", "I063/SP")
    spec = CategorySpec(category=63, name="Sensor Status Reports", edition="1.6", uap=uap, items=items)
    return Decoder(registry=SpecRegistry([spec]), editions={63: "1.6"}, on_error="raise")


def decode_cat063(path):
    """{I063/050 (SAC, SIC): items} of each record of the file."""
    out = {}
    for m in cat063_decoder().decode(path.read_bytes()):
        assert m.category == 63
        src = m.items["I063/050"]
        out[(src["SAC"], src["SIC"])] = m.items
    return out


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A store with one successful run (range gains estimated, so that I063/080 carries them)."""
    settings = RunSettings(estimate_range_gain=True, cat063_sac=25, cat063_sic=201, cat063_service_id=7)
    return simulated_run_store(tmp_path_factory.mktemp("cat063"), dict(start_time=START, **SMALL), settings,
                               name="done.duckdb")


@pytest.fixture
def db(done, tmp_path):
    path = tmp_path / "radalign.duckdb"
    shutil.copy(done, path)
    return path


def expected(db):
    rows = query(db, """
        SELECT b.radar_id, s.sac, s.sic, b.azimuth_bias_deg, b.range_bias_m, b.range_gain,
               t.time_offset_s, t.estimable
        FROM latest_radar_bias b JOIN sites s USING (radar_id)
        JOIN latest_radar_time_offset t USING (radar_id) WHERE b.estimable ORDER BY 1""")
    return {(r[1], r[2]): r for r in rows}


def test_every_estimable_radar_within_one_lsb(db, tmp_path):
    want = expected(db)
    assert len(want) >= 3
    out = export_mod.export_run(db, tmp_path / "x", format="cat063")
    assert [p.name for p in out] == ["run1_cat063.ast"]
    got = decode_cat063(out[0])
    assert set(got) == set(want)
    finished = query(db, "SELECT finished_at FROM runs WHERE run_id = 1")[0][0]
    tod_s = (finished - finished.replace(hour=0, minute=0, second=0, microsecond=0)).total_seconds()
    for key, (rid, _, _, az, rb, gain, off, off_ok) in want.items():
        it = got[key]
        assert (it["I063/010"]["SAC"], it["I063/010"]["SIC"]) == (25, 201)
        assert it["I063/015"]["SI"] == 7
        assert abs(it["I063/030"]["ToM"] - tod_s) <= 1 / 128
        assert it["I063/060"]["CON"] == 0 and it["I063/060"]["SSR"] == 0
        assert abs(it["I063/081"]["SAB"] - az) <= 360 / 65536, rid
        assert abs(it["I063/080"]["SRB"] * NM - rb) <= NM / 128, rid
        assert abs(it["I063/080"]["SRG"] - gain) <= 1e-5, rid
        assert off_ok and abs(it["I063/070"]["TSB"] - off * 1000) <= 1.0, rid
    # values are rounded, not truncated: half an LSB at most
    for key, (rid, _, _, az, rb, gain, off, _) in want.items():
        assert abs(got[key]["I063/081"]["SAB"] - az) <= 0.5 * 360 / 65536 + 1e-12


def test_sign_conventions_match_the_tables(db, tmp_path):
    """Measure a target with the tables' model (measured = true x (1 + gain) + bias, azimuth
    measured = true + bias, stamp = true time + offset), correct it the CAT063 way with the decoded
    values: the true values come back to within what one LSB of each item allows."""
    want = expected(db)
    got = decode_cat063(export_mod.export_run(db, tmp_path, format="cat063")[0])
    true_range_m, true_az_deg, true_t_s = 150_000.0, 123.4, 3600.0
    for key, (rid, _, _, az, rb, gain, off, _) in want.items():
        measured_range = true_range_m * (1 + gain) + rb
        measured_az = true_az_deg + az
        stamp = true_t_s + off
        it = got[key]
        srg, srb_m = it["I063/080"]["SRG"], it["I063/080"]["SRB"] * NM
        corrected_range = (measured_range - srb_m) / (1 + srg)
        assert abs(corrected_range - true_range_m) <= NM / 256 + true_range_m * 0.5e-5 + 1e-6, rid
        assert abs((measured_az - it["I063/081"]["SAB"]) - true_az_deg) <= 180 / 65536 + 1e-9, rid
        assert abs((stamp - it["I063/070"]["TSB"] / 1000) - true_t_s) <= 0.5e-3 + 1e-9, rid


def _set(db, sql, params=()):
    con = connect(db)
    try:
        con.execute(sql, list(params))
    finally:
        con.close()


def test_radar_without_sac_sic_skipped_and_values_clamped(db, tmp_path):
    want = sorted(expected(db).values())
    gone, big = want[0][0], want[1][0]
    _set(db, "UPDATE sites SET sac = NULL, sic = NULL WHERE radar_id = ?", [gone])
    _set(db, "UPDATE radar_bias SET range_bias_m = 1e6, azimuth_bias_deg = -500 WHERE radar_id = ?", [big])
    _set(db, "UPDATE radar_time_offset SET time_offset_s = 40 WHERE radar_id = ?", [big])
    warnings = []
    path = export_mod.export_cat063(db, tmp_path / "c.ast", on_warning=warnings.append)
    got = decode_cat063(path)
    assert len(got) == len(want) - 1
    assert all(rid != gone for rid in got)
    assert any(gone in w and "sac/sic" in w for w in warnings)
    assert sum(big in w and "clamped" in w for w in warnings) == 3
    it = got[(want[1][1], want[1][2])]
    assert it["I063/080"]["SRB"] == pytest.approx(32767 / 128)
    assert it["I063/081"]["SAB"] == pytest.approx(-32768 * 360 / 65536)
    assert it["I063/070"]["TSB"] == 32767


def test_not_estimable_clock_leaves_out_070(db, tmp_path):
    want = sorted(expected(db).values())
    _set(db, "UPDATE radar_time_offset SET estimable = false WHERE radar_id = ?", [want[0][0]])
    got = decode_cat063(export_mod.export_cat063(db, tmp_path / "c.ast"))
    assert "I063/070" not in got[(want[0][1], want[0][2])]
    assert "I063/070" in got[(want[1][1], want[1][2])]


def test_cli_export_cat063(db, tmp_path):
    r = cli("export", "--db", db, "--out", tmp_path / "out", "--format", "cat063", "--cat063-sac", "9")
    assert r.returncode == 0, r.stderr
    path = tmp_path / "out" / "run1_cat063.ast"
    assert r.stdout.strip() == str(path)
    got = decode_cat063(path)
    assert {it["I063/010"]["SAC"] for it in got.values()} == {9}
    assert {it["I063/010"]["SIC"] for it in got.values()} == {201}
    r = cli("export", "--db", db, "--out", tmp_path / "out", "--format", "xml")
    assert r.returncode == 2 and "--format 'xml'" in r.stderr


def test_workflow_writes_cat063(done, tmp_path):
    """`[outputs] cat063` in a workflow: the job writes the file for its run."""
    from pipeline.jobs.workflow import load_workflow, run_job
    sim_dir = done.parent / "sim"
    wf_path = tmp_path / "job.toml"
    wf_path.write_text(f"""
[job]
name = "t"
database = "w.duckdb"
[inputs]
plots = ["{sim_dir / 'plots.parquet'}"]
sites = "{sim_dir / 'sites.csv'}"
[settings]
cat063_sac = 3
cat063_sic = 4
[outputs]
cat063 = "exports/{{date}}.ast"
""")
    assert load_workflow(wf_path).cat063 == "exports/{date}.ast"
    outcome = run_job(wf_path, date=START.date())
    path = tmp_path / "exports" / f"{START.date().isoformat()}.ast"
    assert path in outcome.exported
    got = decode_cat063(path)
    assert len(got) == len(expected(tmp_path / "w.duckdb")) >= 3
    assert {(it["I063/010"]["SAC"], it["I063/010"]["SIC"]) for it in got.values()} == {(3, 4)}
