"""ASTERIX files through `ingest`: checked before anything is written, decoded in parallel."""
from __future__ import annotations

import pyarrow.csv as pacsv
import pytest

from asterix_fixtures import write_cat048
from conftest import query
from pipeline import sim as simulate
from pipeline.errors import InputError
from pipeline.store.ingest import ingest


@pytest.fixture(scope="module")
def case():
    return simulate.simulate_scenario(simulate.ScenarioConfig(seed=3, n_radars=4, hours=0.1,
                                                              n_aircraft_concurrent=40))


def _files(tmp_path, case):
    sites = tmp_path / "sites.csv"
    pacsv.write_csv(case.sites, sites)
    paths = []
    for rid in ("R01", "R02", "R03"):
        import pyarrow.compute as pc
        mine = case.plots.filter(pc.equal(case.plots.column("radar_id"), rid))
        paths.append(write_cat048(tmp_path / f"{rid}.pcap", mine, case.sites, framing="pcap", encoder="numpy"))
    return sites, paths


def test_several_recordings_in_one_call(tmp_path, case):
    sites, paths = _files(tmp_path, case)
    db = tmp_path / "a.duckdb"
    summary = ingest(db, [str(p) for p in paths], sites)
    assert [f.status for f in summary.files] == ["loaded"] * 3
    n = query(db, "SELECT radar_id, count(*) FROM plots GROUP BY ALL ORDER BY 1")
    want = {rid: sum(1 for r in case.plots.column("radar_id").to_pylist() if r == rid)
            for rid in ("R01", "R02", "R03")}
    assert dict(n) == want
    # Again: every file is recognised by its content and nothing is added.
    again = ingest(db, [str(p) for p in paths], sites)
    assert [f.status for f in again.files] == ["already ingested"] * 3


def test_a_bad_recording_among_good_ones_writes_nothing(tmp_path, case):
    sites, paths = _files(tmp_path, case)
    bad = tmp_path / "noise.ast"
    bad.write_bytes(b"this is not an ASTERIX recording at all" * 50)
    db = tmp_path / "b.duckdb"
    with pytest.raises(InputError) as err:
        ingest(db, [str(paths[0]), str(bad), str(paths[1])], sites)
    assert "noise.ast" in str(err.value)
    if db.exists():
        assert query(db, "SELECT count(*) FROM plots")[0][0] == 0
        assert query(db, "SELECT count(*) FROM ingested_files")[0][0] == 0
        assert query(db, "SELECT count(*) FROM sites")[0][0] == 0


def test_raw_recording_needs_a_date_before_anything_is_written(tmp_path, case):
    sites, paths = _files(tmp_path, case)
    raw = write_cat048(tmp_path / "R04.ast", case.plots.slice(0, 50), case.sites, framing="raw",
                       encoder="numpy")
    db = tmp_path / "c.duckdb"
    with pytest.raises(InputError) as err:
        ingest(db, [str(paths[0]), str(raw)], sites)
    assert "--date" in str(err.value) and "R04.ast" in str(err.value)
    if db.exists():
        assert query(db, "SELECT count(*) FROM plots")[0][0] == 0
