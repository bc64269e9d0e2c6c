# All set-up happens here, so a fresh machine needs only Python >= 3.11 and gcc.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-full bench bench-alloc bench-codegen lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml requirements-lock.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c requirements-lock.txt -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rotorftc demo

test: $(STAMP)
	$(PY) -m pytest -q

test-full: $(STAMP)
	$(PY) -m pytest -q -m ''

bench: $(STAMP)
	$(PY) benchmarks/bench_compiled.py
	$(PY) benchmarks/bench_alloc.py
	$(PY) benchmarks/bench_codegen.py
	$(PY) benchmarks/bench_study.py
	$(PY) benchmarks/bench_loop.py
	$(PY) benchmarks/bench_fused.py
	$(PY) benchmarks/bench_campaign.py
	$(PY) benchmarks/bench_fdd.py

bench-alloc: $(STAMP)
	$(PY) benchmarks/bench_alloc.py

bench-codegen: $(STAMP)
	$(PY) benchmarks/bench_codegen.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build .pytest_cache .ruff_cache
