# roca-jax. Every target creates .venv (and reinstalls the project into it) when it is missing
# or older than pyproject.toml / constraints.txt.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
PY := $(VENV)/bin/python

TASK ?= navigation5x5
# slots: frozen SLATE on rendered frames (ROCA; pre-trains the task's SLATE first when no
# checkpoint exists); state: ground-truth object vectors (ROCA:state).
OBS ?= slots
# The agent: roca, or a comparison system of the paper (`python -m roca_jax.train --help`
# lists them; README.md too). sac_cnn and roca_cswm read raw frames (OBS is not passed).
ALGO ?= roca
SEEDS ?= 1
PRESET ?=
ARGS ?=
RUN ?=

.PHONY: venv train evaluate pretrain test test-learning bench lint montage index clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

# ALGO (default ROCA) on TASK. The run folder (runs/<task>-<preset>-<obs>[-<algo>]-s<seeds>/)
# gets config.json,
# metrics.jsonl, TensorBoard events, checkpoints (the final one included), eval_curve.png
# and, once finished, policy/ (the policies alone, for `make evaluate`).
train: $(STAMP)
	$(PY) -m roca_jax.train --task $(TASK) --algo $(ALGO) $(if $(filter sac_cnn roca_cswm,$(ALGO)),,--obs $(OBS)) --seeds $(SEEDS) $(if $(PRESET),--preset $(PRESET)) $(ARGS)

# Replay a run's saved policies: RUN=runs/<folder> [ARGS="--episodes 100 --out eval.json"].
evaluate: $(STAMP)
	@test -n "$(RUN)" || { echo "make evaluate needs RUN=<a run folder of make train>, e.g. RUN=runs/navigation5x5-quick-slots-s1" >&2; exit 2; }
	$(PY) -m roca_jax.evaluate --run-dir $(RUN) $(ARGS)

# SLATE pre-training for TASK: random-policy frames under data/slate/, the run (and the
# parameters ROCA finds by task name) under checkpoints/slate/<Task>/.
pretrain: $(STAMP)
	$(PY) -m roca_jax.pretrain --task $(TASK) $(if $(PRESET),--preset $(PRESET)) $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder

test-learning: $(STAMP)
	$(PY) -m pytest -q -m slow -o addopts=""

DEVICE = $$($(PY) -c "import jax; print(jax.devices()[0].platform)")

bench: $(STAMP)
	$(PY) -m experiments.bench_envs --out experiments/results/bench_envs_$(DEVICE).json
	$(PY) -m experiments.bench_updates --loop --obs state slots --out experiments/results/bench_updates_$(DEVICE).json
	$(PY) -m experiments.bench_reaching --sizes 16 1024 4096 --out experiments/results/bench_reaching_$(DEVICE).json
	$(PY) -m experiments.bench_slate --out experiments/results/bench_slate_$(DEVICE).json

lint: $(STAMP)
	$(VENV)/bin/ruff check .

montage: $(STAMP)
	$(PY) -m experiments.shapes2d_montage

index: $(STAMP)
	$(PY) -m experiments.results_index

clean:
	rm -rf $(VENV) .pytest_cache
