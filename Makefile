# make demo: set up .venv if needed, run the paper's experiment on the digital twin.
# make test: set up .venv if needed, lint (ruff, mypy), run the test suite (this is what CI runs).
# make lint: ruff and mypy only; `make fix` applies ruff's safe fixes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint fix bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,slicer,hardware,dev,fast,imaging]'
	# compile the optional numba fitness kernel once into its on-disk cache (no-op without numba)
	$(BIN)/python -c "from trusbot.calibration.stage_fitness_kernel import compiled_kernel; compiled_kernel()"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trusbot demo --out trusbot-demo --force

test: lint
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/mypy

fix: $(STAMP)
	$(BIN)/ruff check --fix src tests

# Writes bench/RESULTS.md (~15 min on 2 cores). The pose-design part of bench/methods.py
# (--part design, ~5 min) is run by hand.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench,fast]'
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/calibration.py
	$(BIN)/python bench/demo.py
	$(BIN)/python bench/pso_peers.py --seeds 20
	$(BIN)/python bench/methods.py --robots 50 --part methods
	$(BIN)/python bench/uncertainty.py --robots 150

clean:
	rm -rf $(VENV) trusbot-demo
