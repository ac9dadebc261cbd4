# make demo: set up .venv if needed, run the paper's experiment on the digital twin.
# make test: set up .venv if needed, run the test suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,slicer]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trusbot demo --out trusbot-demo

test: $(STAMP)
	$(BIN)/python -m pytest

# Writes bench/RESULTS.md. The methods study (bench/methods.py, ~15 min) is run by hand.
bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	$(BIN)/python bench/kinematics.py
	$(BIN)/python bench/calibration.py
	$(BIN)/python bench/demo.py
	$(BIN)/python bench/pso_peers.py --seeds 20

clean:
	rm -rf $(VENV) trusbot-demo
