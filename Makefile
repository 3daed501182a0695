# Every target does its own set-up: a fresh clone needs only python3 (>= 3.11) and make.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv test demo bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	MAVLINK20=1 $(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m sim_bridge.demo

bench: $(STAMP)
	$(PY) benchmarks/bench_pipeline.py
	$(PY) benchmarks/bench_sim.py --episodes 5 --repeats 3
	$(PY) benchmarks/bench_service.py --seconds 20

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
