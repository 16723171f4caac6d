# roca-jax. Every target creates .venv (and reinstalls the project into it) when it is missing
# or older than pyproject.toml / constraints.txt.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
PY := $(VENV)/bin/python

TASK ?= navigation5x5
OBS ?= state
SEEDS ?= 1
PRESET ?=
ARGS ?=

.PHONY: venv train pretrain test test-learning bench lint montage clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

train: $(STAMP)
	$(PY) -m roca_jax.train --task $(TASK) --obs $(OBS) --seeds $(SEEDS) $(if $(PRESET),--preset $(PRESET)) $(ARGS)

# SLATE pre-training for TASK: random-policy frames under data/slate/, the run (and the
# parameters ROCA finds by task name) under checkpoints/slate/<Task>/.
pretrain: $(STAMP)
	$(PY) -m roca_jax.pretrain --task $(TASK) $(if $(PRESET),--preset $(PRESET)) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q

test-learning: $(STAMP)
	$(PY) -m pytest -q -m slow -o addopts=""

DEVICE = $$($(PY) -c "import jax; print(jax.devices()[0].platform)")

bench: $(STAMP)
	$(PY) -m experiments.bench_envs --out experiments/results/bench_envs_$(DEVICE).json
	$(PY) -m experiments.bench_updates --loop --out experiments/results/bench_updates_$(DEVICE).json
	$(PY) -m experiments.bench_reaching --sizes 16 1024 4096 --out experiments/results/bench_reaching_$(DEVICE).json

lint: $(STAMP)
	$(VENV)/bin/ruff check .

montage: $(STAMP)
	$(PY) -m experiments.shapes2d_montage

clean:
	rm -rf $(VENV) .pytest_cache
