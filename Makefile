# Two entry points: `make demo` runs the main job, `make test` runs the tests.
# Both create .venv when it is missing and install what they need.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
# pytest-xdist workers for `make test`: one per core of the 2-core CI machine (tests/conftest.py gives each one thread)
TEST_WORKERS ?= 2

.PHONY: demo test test-fast lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml integrations/lerobot_policy_fewt/pyproject.toml
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install --quiet -e ".[dev]"
	$(BIN)/pip install --quiet --no-deps lerobot==0.4.4  # its torch pin excludes ours: pyproject's lerobot extra
	$(BIN)/pip install --quiet --no-deps -e integrations/lerobot_policy_fewt
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/fewt quickstart --budget-minutes 30 --out runs/quickstart

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mkdocs build --strict  # not --quiet: it drops the warnings that --strict would fail on
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist load --maxschedchunk 1 --durations=25  # the slowest tests, so a CI log says where its time goes

# The quick tier while working: lint and every test not marked slow (no training runs, rollouts,
# exports or notebooks). `make test` stays the full suite that CI runs.
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist load -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_wavelets.py
	$(BIN)/python benchmarks/bench_blocks.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
