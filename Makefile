# Convenience targets; each makes its own venv (.venv) so they work where the system
# Python refuses global pip installs.
PY ?= python3
VENV := .venv

.PHONY: run test lint bench clean

$(VENV)/bin/quadmj: pyproject.toml
	$(PY) -m venv $(VENV)
	$(VENV)/bin/pip install -q '.[test]'
	touch $@

run: $(VENV)/bin/quadmj
	$(VENV)/bin/quadmj track --task 2

test: $(VENV)/bin/quadmj
	$(VENV)/bin/python -m pytest -q

lint: $(VENV)/bin/quadmj
	$(VENV)/bin/ruff check quadmj tests benchmarks
	$(VENV)/bin/ruff format --check quadmj tests benchmarks

bench: $(VENV)/bin/quadmj
	$(VENV)/bin/python benchmarks/bench_newton.py

clean:
	rm -rf $(VENV) runs build *.egg-info
