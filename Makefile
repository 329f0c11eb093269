# Two commands do everything on a fresh clone: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-from-pyproject

.PHONY: run test bench clean help

help:
	@echo "make run    - set up .venv if needed, then the main job"
	@echo "make test   - set up .venv if needed, then the test suite"
	@echo "make bench  - speed benchmarks (plant, control step)"

# (Re)create the venv from the pins in pyproject.toml whenever they change.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	@touch $@

run: $(STAMP)
	$(PY) -m plant_sim step --valve 0.1 --t-end 0.3 --no-load

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .hypothesis
