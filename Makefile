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
	$(BIN)/python -m pip install --quiet -e '.[test,slicer,hardware,dev,fast]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trusbot demo --out trusbot-demo

test: lint
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/mypy

fix: $(STAMP)
	$(BIN)/ruff check --fix src tests

# Writes bench/RESULTS.md. The methods study (bench/methods.py, ~15 min) is run by hand.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/calibration.py
	$(BIN)/python bench/demo.py
	$(BIN)/python bench/pso_peers.py --seeds 20

clean:
	rm -rf $(VENV) trusbot-demo
