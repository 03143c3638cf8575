# Two commands do all the set-up on a fresh machine: `make test` and `make train`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test test-simulator train train-preview paper lint bench tune clean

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

# The simulator's tests on another Python, where the torch file of these machines does
# not install: `make test-simulator PYTHON=python3.13` (its own venv). Without torch the
# SB3 face, PPO and the scripts are left out; the rest is rail_env's doctests, the env's
# tests (Gymnasium's checker among them) and those of its parts. The packages are
# pyproject.toml's, with its ranges (tests/test_readme.py holds the two lists equal).
SIM_VENV := .venv-simulator-$(notdir $(PYTHON))
SIM_PACKAGES := 'numpy>=1.26,<3' 'scipy>=1.11,<2' 'matplotlib>=3.8,<4' 'gymnasium>=1.0,<2' \
  'control>=0.10,<0.11' 'pyyaml>=6' 'threadpoolctl>=3.1' 'numba>=0.61' \
  'pytest>=8' 'pytest-xdist>=3.5' 'hypothesis>=6.100'
SIM_TESTS := rail_env tests/test_env.py tests/test_vector_env.py tests/test_actuators.py \
  tests/test_comfort.py tests/test_files.py tests/test_integrator.py tests/test_model.py \
  tests/test_params.py tests/test_tracks.py tests/test_records.py \
  tests/test_ride_spectrum.py tests/test_track_spectrum.py

test-simulator:
	$(PYTHON) -m venv $(SIM_VENV)
	$(SIM_VENV)/bin/pip install --quiet $(SIM_PACKAGES)
	PYTHONPATH=. $(SIM_VENV)/bin/python -m pytest -n 2 -q -o testpaths= \
	  --ignore=rail_env/envs/sb3_vector.py $(SIM_TESTS)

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
