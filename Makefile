# make demo: set up .venv if needed, run the paper's experiment on the digital twin.
# make test: set up .venv if needed, lint (ruff, mypy), run the test suite but its `slow` studies
#            (CI, .ci/run, runs this, then the slow ones).
# make lint: ruff and mypy only; `make fix` applies ruff's safe fixes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint fix docs bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,slicer,hardware,plc,dev,fast,imaging]'
	# compile the optional numba fitness kernel once into its on-disk cache (no-op without numba)
	$(BIN)/python -c "from trusbot.calibration.stage_fitness_kernel import compiled_kernel; compiled_kernel()"
	# parse the PLC program once into its on-disk cache (blark's Earley parser: ~16 s for plc/)
	$(BIN)/python -c "from trusbot.st.source import load_units; load_units()"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trusbot demo --out trusbot-demo --force

# -n auto: one pytest worker per core (pytest-xdist); loadfile keeps a file's tests, and its
# module fixtures, on one worker. The `slow` studies are left out (pyproject.toml); CI runs
# them after this (.ci/run), or: $(BIN)/python -m pytest -m slow
test: lint
	$(BIN)/python -m pytest -n auto --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/mypy

fix: $(STAMP)
	$(BIN)/ruff check --fix src tests

# docs/cli.md (from the CLI's parser) and docs/layout.md (from src/): tests/test_docs.py fails when stale
docs: $(STAMP)
	$(BIN)/python -m trusbot.cli._docs

# Writes bench/RESULTS.md (~15 min on 2 cores). The pose-design part of bench/methods.py
# (--part design, ~5 min) is run by hand.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench,fast]'
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/planning.py
	$(BIN)/python bench/calibration.py
	$(BIN)/python bench/demo.py
	$(BIN)/python bench/pso_peers.py --seeds 20
	$(BIN)/python bench/methods.py --robots 50 --part methods
	$(BIN)/python bench/uncertainty.py --robots 150
	$(BIN)/python bench/compliance.py --sets 100 --sets-for paper=25 paper-load=25 load-other=25

clean:
	rm -rf $(VENV) trusbot-demo
