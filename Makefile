# All targets bootstrap .venv from a bare python3 first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev
BENCH_STAMP := $(VENV)/.installed-bench

.PHONY: install test lint demo bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install -q -e ".[dev,bench]"
	touch $@

install: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint
	$(PY) -m pytest -q

demo: $(STAMP)
	mkdir -p figures
	for policy in random pursuit intercept; do \
		$(PY) -m uavdef_jax.rollout --policy $$policy --num-uavs 5 --episodes 4096 \
			--plot figures/$$policy.png || exit 1; \
	done

bench: $(BENCH_STAMP)
	$(PY) -m benchmarks.env
	$(PY) -m benchmarks.env_breakdown

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
