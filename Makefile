# Two commands do all the set-up on a fresh machine: `make test` and `make train`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test train train-preview paper lint bench tune clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -n 2 -q

# The default agent: PPO on the secondary suspension (runs/ppo-secondary-ideal-s0, or
# -2, -3... if a run started in that one), then its evaluation against the passive
# bogie, PID, skyhook, LQR, LQG and MPC on held-out tracks (report in <run>/eval).
train: $(STAMP)
	$(BIN)/python train.py --placement secondary
	$(BIN)/python evaluate.py --placement secondary

# The same with 0.5 s of the track ahead in the observation
# (runs/ppo-secondary-ideal-preview0.5-s0); the evaluation adds the preview MPC.
train-preview: $(STAMP)
	$(BIN)/python train.py --placement secondary --preview 0.5
	$(BIN)/python evaluate.py --placement secondary

# The paper's experiment: the passive bogie under a unit step, against the exact solution.
paper: $(STAMP)
	$(BIN)/python -m rail_env.demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_integrator.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_startup.py
	$(BIN)/python benchmarks/bench_records.py

# Re-tune every classical baseline from scratch and ship the gains (agents/gains/*.json),
# two cases at a time (33 min on 2 cores on 2026-12-23).
tune: $(STAMP)
	rm -f runs/tune/*.db
	for c in pid skyhook lqr; do for p in secondary primary both; do for a in ideal lag hydraulic; do \
	  echo "$$c $$p $$a"; \
	done; done; done | xargs -P 2 -L 1 sh -c \
	  '$(BIN)/python -m agents.tune --controller $$0 --placement $$1 --actuator $$2 --write-gains --no-progress > /dev/null'

clean:
	rm -rf $(VENV)
