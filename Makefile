# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
DEMO   := demo-out

.PHONY: demo test bench clean check-duckdb14

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	# An editable install leaves the package uncompiled; with PYTHONDONTWRITEBYTECODE set
	# (as on our machines) every command would compile it again (0.1 CPU s of its start).
	$(PY) -m compileall -q pipeline
	touch $(STAMP)

# Two workers (the machine's cores); a test module stays on one worker, so its
# module fixtures (simulated stores) are built once.
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadscope

demo: $(STAMP)
	$(VENV)/bin/radalign demo --out $(DEMO)

bench: $(STAMP)
	$(PY) benchmarks/bench_ingest.py
	$(PY) benchmarks/bench_alignment.py
	$(PY) benchmarks/bench_run.py
	$(PY) benchmarks/bench_asterix.py
	$(PY) benchmarks/coverage.py

# Opens a store in DuckDB 1.4 LTS (installs duckdb<1.5 into a temporary venv):
# not part of `make test`.  DB=demo-out/radalign.duckdb checks the demo's store.
check-duckdb14: $(STAMP)
	$(PY) benchmarks/check_duckdb14.py $(if $(DB),--db $(DB))

clean:
	rm -rf $(VENV) $(DEMO) *.egg-info build dist
