# All set-up happens here, so a fresh machine needs only Python >= 3.11 and gcc.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-full docs bench bench-alloc bench-codegen bench-studies lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml requirements-lock.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# setuptools' note on editable installs of a flat layout is set-up noise, not the user's.
	PYTHONWARNINGS="ignore::UserWarning:setuptools.command.editable_wheel" \
		$(PY) -m pip install --quiet -c requirements-lock.txt -e '.[test,docs]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rotorftc demo

# Test files are spread over the cores (pytest-xdist), one file per worker so that a file's
# module fixtures are built once.
test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadfile

test-full: $(STAMP)
	ROTORFTC_HYPOTHESIS=explore $(PY) -m pytest -q -n auto --dist loadfile -m ''
	$(MAKE) docs

# The HTML site (docs/_build/html/index.html): guides, theory notes, API reference from the
# docstrings. A warning fails the build.
docs: $(STAMP)
	rm -rf docs/_build docs/generated
	$(PY) -m sphinx -b html -W --keep-going -q -E docs docs/_build/html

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

# Each study's wall time as `rotorftc study run` (minutes); QUICK=1 for shortened runs.
bench-studies: $(STAMP)
	$(PY) benchmarks/bench_studies.py $(if $(QUICK),--quick,)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build .pytest_cache .ruff_cache docs/_build docs/generated
