# All targets bootstrap .venv from a bare python3 first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev
BENCH_STAMP := $(VENV)/.installed-bench
RUN_DIR ?= runs/default

.PHONY: install test lint train demo bench clean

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

# Trains configs/default.yaml into $(RUN_DIR) (continuing it if it exists) and evaluates the
# policy with the best greedy success during training on 2048 fresh episodes.
train: $(STAMP)
	$(PY) train.py --config configs/default.yaml --run-dir $(RUN_DIR) \
		$$(test -f $(RUN_DIR)/config.yaml && echo --resume)
	$(PY) -m uavdef_jax.evaluate --run-dir $(RUN_DIR) --num-uavs 5 --checkpoint best

demo: $(STAMP)
	mkdir -p figures
	for policy in random pursuit intercept; do \
		$(PY) -m uavdef_jax.rollout --policy $$policy --num-uavs 5 --episodes 4096 \
			--plot figures/$$policy.png || exit 1; \
	done

bench: $(BENCH_STAMP)
	$(PY) -m benchmarks.env
	$(PY) -m benchmarks.env_breakdown
	$(PY) -m benchmarks.replay
	$(PY) -m benchmarks.train

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
