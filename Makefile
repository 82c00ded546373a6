# uniintervene_trl: set-up, tests, demo and benchmarks.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export LP_NUM_THREADS ?= 0

.PHONY: install test demo bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,vlm,teleop,ray]"  # vlm: the backbone tests (tiny offline configs, ~10 s); teleop: the device libraries' error paths; ray: the grid runner
	touch $(STAMP)

install: $(STAMP)

LINT_PATHS := uniintervene_trl envs recipes tests bench notebooks

test: $(STAMP)
	$(PY) -m ruff check $(LINT_PATHS)
	$(PY) -m pytest

demo: $(STAMP)
	$(PY) recipes/demo.py

bench: $(STAMP)
	$(PY) bench/env_throughput.py
	$(PY) bench/sac_throughput.py --env-steps 1000
	$(PY) bench/critic_latency.py
	$(PY) bench/recovery_latency.py
	$(PY) bench/agentic_step.py

lint: $(STAMP)
	$(PY) -m ruff check $(LINT_PATHS)

clean:
	rm -rf $(VENV) .pytest_cache
