# All targets bootstrap .venv from a bare python3 first. Packages are installed without
# byte-compiling them (--no-compile: half the install time); Python compiles the modules
# it imports, once, on first import.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-dev
BENCH_STAMP := $(VENV)/.installed-bench
RUN_DIR ?= runs/default

.PHONY: install test lint train demo bench results leaderboard clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -e ".[dev]"
	touch $@

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install -q --no-compile -e ".[dev,bench]"
	touch $@

install: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# One pytest worker per core (most of a test's time is XLA compiling); a
# module's tests share a worker, so its module-scoped fixtures run once, and the modules
# are handed out in tests/conftest.py's order, the slowest first (--no-loadscope-reorder:
# xdist would otherwise order them by their number of tests). The 25 slowest tests are
# listed at the end.
test: lint
	$(PY) -m pytest -q -n auto --dist loadfile --no-loadscope-reorder --durations=25

# Trains configs/default.yaml into $(RUN_DIR) (continuing it if it exists) on every device
# that divides its sizes (both cores of a 2-core CPU: 1.47x one device, BENCHMARKS.md) and
# evaluates the policy with the best greedy success during training on 2048 fresh episodes.
DEVICES ?= all
train: $(STAMP)
	$(PY) train.py --config configs/default.yaml --run-dir $(RUN_DIR) --devices $(DEVICES) \
		$$(test -f $(RUN_DIR)/config.yaml && echo --resume)
	$(PY) -m uavdef_jax.evaluate --run-dir $(RUN_DIR) --num-uavs 5 --checkpoint best

demo: $(STAMP)
	mkdir -p figures
	for policy in random pursuit intercept; do \
		$(PY) -m uavdef_jax.rollout --policy $$policy --num-uavs 5 --episodes 4096 \
			--plot figures/$$policy.png || exit 1; \
	done

# Every number of RESULTS.md, in the order it was measured (hours on a 2-core CPU; each
# step resumes or skips what a previous call finished, so it can be interrupted).
results: $(STAMP)
	$(PY) train.py --seeds 0 1 2 3 4 --run-dir runs/default-seeds \
		$$(test -f runs/default-seeds/seed_0/config.yaml && echo --resume)
	$(PY) -m uavdef_jax.experiments.sweep_eval --run-dir runs/default-seeds --num-uavs 5 --episodes 10000
	$(PY) -m uavdef_jax.experiments.sweep_eval --run-dir runs/default-seeds --num-uavs 10 20 30 50 \
		--episodes 2000
	$(PY) train.py --sweep configs/sweeps/ablations.yaml --seeds 0 1 2 --run-dir runs/ablations \
		$$(test -f runs/ablations/sweep.json && echo --resume)
	$(PY) train.py --config configs/hard.yaml --seeds 0 1 2 --run-dir runs/hard-seeds \
		$$(test -f runs/hard-seeds/seed_0/config.yaml && echo --resume)
	$(PY) -m uavdef_jax.experiments.sweep_eval --run-dir runs/hard-seeds --num-uavs 3 --episodes 10000
	$(PY) train.py --config configs/paper.yaml --seeds 0 1 --run-dir runs/paper-seeds \
		$$(test -f runs/paper-seeds/seed_0/config.yaml && echo --resume)
	$(PY) -m uavdef_jax.experiments.sweep_eval --run-dir runs/paper-seeds --num-uavs 5 --episodes 10000
	$(PY) -m uavdef_jax.export --run-dir runs/default-seeds/seed_4 --out pretrained/default-5uav \
		--force
	$(PY) -m uavdef_jax.experiments.figures --sweep runs/default-seeds --policy pretrained/default-5uav \
		--out docs/figures

# Every method (the heuristics, the planner, the DDPG/TD3 learner, IPPO and MAPPO) on every
# scenario (docs/leaderboard.md, docs/leaderboard.json and docs/figures/leaderboard.png;
# docs/protocol.md): about 4 hours a learner on a 2-core CPU, each result kept as soon as
# it exists, so it can be interrupted and called again.
leaderboard: $(STAMP)
	$(PY) -m uavdef_jax.experiments.leaderboard

# Every benchmark (sized to take under ~40 minutes on a 2-core CPU), rewriting its section of
# BENCHMARKS.md and its JSON in benchmarks/results; the figures last, from those JSONs.
# On a GPU machine: bash benchmarks/gpu.sh (10 minutes, into benchmarks/results/gpu).
bench: $(BENCH_STAMP)
	$(PY) -m benchmarks.env
	$(PY) -m benchmarks.env_breakdown
	$(PY) -m benchmarks.replay
	$(PY) -m benchmarks.train
	$(PY) -m benchmarks.devices
	$(PY) -m benchmarks.flops
	$(PY) -m benchmarks.scaling
	$(PY) -m benchmarks.seeds
	$(PY) -m benchmarks.sweep
	$(PY) -m benchmarks.pbt
	$(PY) -m benchmarks.figures

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
