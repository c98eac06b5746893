"""Prove that a radalign store opens in DuckDB 1.4 LTS: every table and view, and the README's queries.

    .venv/bin/python benchmarks/check_duckdb14.py [--db PATH] [--python PATH]   (or: make check-duckdb14)

Without --db a small store is made with this radalign (simulated, ingested,
one run).  Without --python a temporary virtual environment gets
``pip install 'duckdb<1.5'`` (needs the package index: not part of
``make test``).  The store is then opened read-only by DuckDB 1.4 in that
interpreter, which counts the rows of every table and view and runs each
```sql block of README.md's "Querying the results".  Exit 0 when all answer.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Runs inside the DuckDB 1.4 interpreter: argv = store, JSON list of queries.
CHILD = r'''
import json, sys
import duckdb
db, queries = sys.argv[1], json.loads(sys.argv[2])
out = {"duckdb": duckdb.__version__, "objects": [], "queries": [], "failed": 0}
con = duckdb.connect(db, read_only=True)
names = con.execute("SELECT table_name, table_type FROM information_schema.tables "
                    "WHERE table_schema = 'main' ORDER BY table_type, table_name").fetchall()
for name, kind in names:
    try:
        n = con.execute(f'SELECT count(*) FROM "{name}"').fetchall()[0][0]
        out["objects"].append([kind, name, n, None])
    except Exception as exc:
        out["objects"].append([kind, name, None, str(exc).splitlines()[0]])
        out["failed"] += 1
for q in queries:
    try:
        rows = con.execute(q).fetchall()
        out["queries"].append([q.strip().splitlines()[0], len(rows), None])
    except Exception as exc:
        out["queries"].append([q.strip().splitlines()[0], None, str(exc).splitlines()[0]])
        out["failed"] += 1
con.close()
print(json.dumps(out))
'''


def readme_queries(db: Path) -> list[str]:
    """The README's example queries, the placeholder aircraft replaced by one of the store's."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    start = text.index("\n## Querying the results\n")
    section = text[start:text.find("\n## ", start + 1)]
    queries = re.findall(r"```sql\n(.*?)```", section, re.S)
    from pipeline import api
    top = api.sql(db, "SELECT aircraft_id FROM latest_fragment GROUP BY 1 ORDER BY count(*) DESC LIMIT 1")
    if top.num_rows:
        queries = [q.replace("'3C6586'", f"'{top.column(0)[0].as_py()}'") for q in queries]
    return queries


def make_store(folder: Path) -> Path:
    from pipeline import api, sim
    sim.simulate(folder / "sim", seed=4, n_radars=5, hours=0.25, n_aircraft_concurrent=50)
    db = folder / "radalign.duckdb"
    api.ingest(db, [folder / "sim" / "plots.parquet"], sites=folder / "sim" / "sites.csv")
    api.run(db)
    return db


def duckdb14_python(folder: Path) -> Path:
    print("installing duckdb<1.5 into a temporary virtual environment ...", flush=True)
    venv.create(folder / "venv", with_pip=True)
    python = folder / "venv" / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "duckdb<1.5"], check=True)
    return python


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", type=Path, help="store to check (default: a small one made now)")
    ap.add_argument("--python", type=Path, help="an interpreter that has duckdb 1.4.x")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    with tempfile.TemporaryDirectory(prefix="radalign-duckdb14-") as tmp:
        folder = Path(tmp)
        db = args.db or make_store(folder)
        from pipeline.store.db import storage_format
        print(f"store {db}: {storage_format(db)}")
        python = args.python or duckdb14_python(folder)
        queries = readme_queries(db)
        done = subprocess.run([str(python), "-c", CHILD, str(db), json.dumps(queries)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            print(f"DuckDB 1.4 could not open {db}:\n{done.stderr.strip()}")
            return 1
        out = json.loads(done.stdout)
    print(f"opened read-only with DuckDB {out['duckdb']}")
    for kind, name, n, err in out["objects"]:
        print(f"  {kind:<10} {name:<26} {'ERROR ' + err if err else f'{n} rows'}")
    for first, n, err in out["queries"]:
        print(f"  README query {first[:60]:<60} {'ERROR ' + err if err else f'{n} rows'}")
    if not out["duckdb"].startswith("1.4"):
        print(f"FAILED: the interpreter has DuckDB {out['duckdb']}, not 1.4.x")
        return 1
    n_views = sum(kind == "VIEW" for kind, *_ in out["objects"])
    print(f"{'FAILED' if out['failed'] else 'OK'}: {len(out['objects']) - n_views} tables, {n_views} views, "
          f"{len(out['queries'])} README queries; {out['failed']} failed")
    return 1 if out["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
